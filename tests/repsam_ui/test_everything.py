""""Segment everything" on a real studio: the compared model's masks colour the cloud and the image, and one click
accepts a picked instance into the session (the mask saved is the generator's)."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.mark.slow  # 256 prompts through the decoder: ~20 s on an idle core
def test_segment_everything_colours_the_frame_and_one_instance_is_accepted(studio, connect, engine):
    b, ui = connect()
    panel = ui.compare.everything
    assert panel.model.value in ui.state.selected_models
    after = studio.events.last_seq
    ui.background(panel.run, "segment everything")
    ev = studio.events.wait("everything", client_id=ui.client.client_id, after=after, timeout=120)
    masks = ui.state.everything
    assert ev.data["masks"] == len(masks) > 0 and ui.state.color_mode == "Everything"
    from repsam_ui.everything_panel import STUDIO

    assert all(m["predicted_iou"] > STUDIO["pred_iou_thresh"] and m["stability_score"] >= STUDIO["stability_score_thresh"]
               for m in masks)
    img = ui.viewport.scene_image()
    inside = masks[0]["segmentation"]
    assert not np.array_equal(img[inside], ui.state.frame.rgb[inside])  # the instance is coloured on the image
    # the same masks come from the engine for the same frame (deterministic, cached embedding)
    again = engine.segment_everything(ui.state.frame, panel.model.value, config=STUDIO)
    assert len(again) == len(masks) and np.array_equal(again[0]["segmentation"], inside)
    panel.pick.value = panel.pick.options[-1]
    after = studio.events.last_seq
    panel.accept()
    acc = studio.events.wait("accepted", client_id=ui.client.client_id, after=after, timeout=30)
    ann = ui.session.session.annotations[-1]
    assert acc.data["id"] == ann.id and ann.area == masks[-1]["area"]

"""The comparison in the viewport: pure panel drawing, and a real studio's per-tab panels, candidates, corrective
clicks, difference view and background embeddings (real viser server and engine, clients over the websocket)."""

from __future__ import annotations

import numpy as np
import pytest

from repsam_ui.compare_view import DIFF, GT, difference_image, grid_shape, node_name, panel_image
from tests.helpers import largest_object_point
from tests.helpers import world as _world


def _click_object(studio, b, ui):
    i, _ = largest_object_point(ui)
    after = studio.events.last_seq
    b.click_scene((0, 0, 0), _world(ui.state.cloud.points[i]))
    return studio.events.wait("masks", client_id=ui.client.client_id, after=after, timeout=120)


@pytest.mark.parametrize("n,shape", [(1, (1, 1)), (3, (3, 1)), (4, (2, 2)), (6, (3, 2)), (7, (4, 2))])
def test_grid_holds_one_to_seven_panels(n, shape):
    assert grid_shape(n) == shape and shape[0] * shape[1] >= n


def test_panel_draws_mask_outline_prompt_and_label():
    rgb = np.full((120, 160, 3), 100, np.uint8)
    mask = np.zeros((120, 160), bool)
    mask[30:90, 40:120] = True
    img = panel_image(rgb, mask, (255, 0, 0), title="sam-tiny", detail="score 0.90",
                      prompt=(np.array([[80.0, 60.0]]), np.array([1]), np.array([10.0, 10.0, 150.0, 110.0])))
    f = img.shape[1] // 160
    assert f >= 3 and img.shape[1] >= 480  # small frames are upscaled so the label is legible
    band = img.shape[0] - 120 * f
    body = img[band:]
    assert body[60 * f, 60 * f, 0] > body[60 * f, 60 * f, 1] + 50  # inside the mask: tinted red
    assert tuple(body[5 * f, 5 * f]) == (100, 100, 100)  # outside: the frame
    assert tuple(body[30 * f, 60 * f]) == (255, 0, 0)  # the outline
    assert (body[60 * f - 2: 60 * f + 3, 80 * f - 2: 80 * f + 3, 1] > 180).any()  # the positive point (green)
    assert (img[:band] > 200).any()  # label text in the band
    assert node_name("run:a/b") == "/compare/run:a_b"


def test_difference_colours_each_models_own_pixels():
    rgb = np.zeros((10, 10, 3), np.uint8)
    a = np.zeros((10, 10), bool)
    b = a.copy()
    a[:, :5] = True
    b[:, 3:] = True
    img = difference_image(rgb, a, b, (255, 0, 0), (0, 0, 255), title="a vs b")
    f = img.shape[1] // 10
    body = img[img.shape[0] - 10 * f:]
    assert body[0, 0, 0] > 150 and body[0, 0, 2] < 50  # only A
    assert body[0, 9 * f, 2] > 150 and body[0, 9 * f, 0] < 50  # only B
    assert body[0, 4 * f].min() > 150  # both: white


def test_masks_arrive_as_viewport_panels_per_tab(studio, connect):
    b1, ui1 = connect()
    b2, ui2 = connect()
    ev = _click_object(studio, b1, ui1)
    models = ui1.state.selected_models
    assert len(models) == 3 and ev.data["models"] == models
    view = ui1.viewport.panels
    assert view.shown and view.keys == [*models, GT]  # ground truth beside the models
    for m in models:
        assert view._handles[m].name == node_name(m)
    assert not ui2.viewport.panels.keys  # the other tab shows nothing
    # a click on a panel is a click on that pixel of the frame (here: a corrective click)
    (cx, cy, z), w, h = view._layout[models[1]]
    target = _world((cx, cy + h * 0.2, z))
    eye = _world((cx, cy + h * 0.2, z - 1.0))
    after = studio.events.last_seq
    b1.click_scene(eye, target - eye)
    sc = studio.events.wait("scene_click", client_id=ui1.client.client_id, after=after)
    assert sc.data == {"hit": "panel", "panel": models[1]}
    masks = studio.events.wait("masks", client_id=ui1.client.client_id, after=after, timeout=120)
    fh, fw = ui1.state.frame.rgb.shape[:2]
    x, y = ui1.state.prompt.points[-1]
    ph, pw = view._panel_hw
    assert abs(x - fw / 2) <= 1 and abs(y - (0.7 * ph - view._band_px) * fw / pw) <= 1
    assert masks.data["corrective"] == sorted(models)  # each model refined its previous mask
    # untick: the panels go and the camera returns to the cloud
    after = studio.events.last_seq
    b1.set_value(ui1.compare.in_viewport, False)
    cv = studio.events.wait("compare_view", client_id=ui1.client.client_id, after=after)
    assert cv.data["panels"] == [] and not view.shown


def test_single_click_candidates_step_and_difference_view(studio, connect):
    b, ui = connect()
    ev = _click_object(studio, b, ui)
    assert set(ev.data["candidates"].values()) == {3}
    preds = ui.state.predictions
    best = {n: p.best for n, p in preds.items()}
    assert {n: r.candidate for n, r in ui.state.results.items()} == best
    after = studio.events.last_seq
    b.set_value(ui.compare.next_btn, True)
    c = studio.events.wait("candidate", client_id=ui.client.client_id, after=after)
    assert c.data["rank"] == 1 and c.data["chosen"] == {n: p.ranked[1] for n, p in preds.items()}
    assert ui.compare.candidate.value == "2nd"
    name = next(iter(preds))
    np.testing.assert_array_equal(ui.state.results[name].mask, preds[name].masks[preds[name].ranked[1]])
    after = studio.events.last_seq
    b.set_value(ui.compare.diff_on, True)
    cv = studio.events.wait("compare_view", client_id=ui.client.client_id, after=after)
    assert cv.data["panels"][-1] == DIFF and len(cv.data["panels"]) == 5


def test_opening_a_frame_embeds_it_and_then_the_next_in_the_background(fresh_embeddings, studio, connect):
    b, ui = connect()
    cid = ui.client.client_id
    ready = studio.events.wait("embeddings_ready", client_id=cid, timeout=120,
                               where=lambda e: e.data["index"] == 0)
    assert ready.data["models"] == sorted(ui.state.selected_models) and not ready.data["errors"]
    nxt = studio.events.wait("next_frame_prefetched", client_id=cid, timeout=120)
    assert nxt.data["index"] == 1
    # only once the tab has been quiet for a while: a person still clicking on this frame gets the cores
    opened = studio.events.events("cloud_sent", client_id=cid)[-1]
    assert nxt.time - opened.time >= studio.config.prefetch_next_after_s
    ev = _click_object(studio, b, ui)  # the click only decodes
    assert all(ev.data["cache_hits"].values())
    after = studio.events.last_seq
    b.set_value(ui.scene.frame, 1)
    studio.events.wait("cloud_sent", client_id=cid, after=after)
    r = studio.events.wait("embeddings_ready", client_id=cid, after=after, timeout=120)
    assert r.data["computed"] == {}  # prefetched while the person looked at frame 0

""""Segment everything" in the Compare tab: SAM's automatic mask generator on the current frame for any compared
model, shown as coloured instances on the point cloud and the image (the Scene's "Everything" colouring), each
accepted into the annotation session with one click.

The work runs through `Engine.segment_everything` on the tab's background runner; the callback returns at once.
"""

from __future__ import annotations

from typing import Any

from repsam_ui.state import ModelResult

__all__ = ["EverythingPanel", "instance_options"]

NONE = "(none yet)"
# the studio's generator: a 16 x 16 grid (a quarter of Meta's 1024 prompts: seconds, not a minute, on a laptop CPU)
# and filters at sam-tiny's calibration (its predicted IoUs run lower than ViT-H's, for which Meta set 0.88 / 0.95)
STUDIO = {"points_per_side": 16, "pred_iou_thresh": 0.7, "stability_score_thresh": 0.85}


def instance_options(masks: list[dict[str, Any]]) -> list[str]:
    """Dropdown labels of the masks, in their order: "k: N px, predicted IoU p"."""
    return [f"{k}: {m['area']} px, predicted IoU {m['predicted_iou']:.2f}" for k, m in enumerate(masks)] or [NONE]


class EverythingPanel:
    """Model picker, the "Segment everything" button, the instance picker and its accept button."""

    def __init__(self, ui, gui) -> None:
        self.ui, self.state, self.engine = ui, ui.state, ui.engine
        with gui.add_folder("Everything"):
            self.model = gui.add_dropdown("Model", options=[NONE], hint="any compared model")
            self.run_btn = gui.add_button("Segment everything")
            self.status = gui.add_markdown("_SAM's automatic mask generator (a 16 x 16 point grid) on this frame._")
            self.pick = gui.add_dropdown("Instance", options=[NONE])
            self.accept_btn = gui.add_button("Accept instance", color="green")
        self.run_btn.on_click(lambda _: self.ui.background(self.run, "segment everything"))
        self.accept_btn.on_click(lambda _: self.ui.background(self.accept, "accept instance"))

    def set_models(self, names: list[str]) -> None:
        """The compared models (called when the selection changes)."""
        opts = list(names) or [NONE]
        if tuple(self.model.options) != tuple(opts):
            self.model.options = opts
            if self.model.value not in opts:
                self.model.value = opts[0]

    def run(self) -> int:
        """Segment everything on the current frame with the picked model; returns how many masks it found."""
        with self.state.lock:
            frame, gen = self.state.frame, self.state.frame_gen
        model = self.model.value
        if frame is None or model == NONE:
            self.ui.notify_info("Segment everything", "Load a frame and tick a model in the Compare tab first.")
            return 0
        self.status.content = f"_segmenting everything with {model}…_"
        masks = self.engine.segment_everything(frame, model, config=STUDIO)
        with self.state.lock:
            if self.state.frame_gen != gen:
                return 0  # the tab moved on to another frame
            self.state.everything, self.state.everything_model = masks, model
        self.pick.options = instance_options(masks)
        self.pick.value = self.pick.options[0]
        self.status.content = f"**{len(masks)}** masks from {model}, coloured on the cloud and the image."
        self.ui.viewport.set_color_mode("Everything", mask_model=self.state.mask_model)
        self.ui.events.record(self.ui.client.client_id, "everything", model=model, masks=len(masks))
        return len(masks)

    def accept(self) -> None:
        """Put the picked instance's mask into the session (as an accepted model mask)."""
        with self.state.lock:
            masks, model, frame = self.state.everything, self.state.everything_model, self.state.frame
        if not masks or self.pick.value == NONE:
            self.ui.notify_info("Nothing to accept", "Press Segment everything first.")
            return
        m = masks[int(self.pick.value.split(":", 1)[0])]
        metrics = self.engine.score_mask(frame, m["segmentation"])
        r = ModelResult(name=model, label=f"{model} (everything)", mask=m["segmentation"],
                        score=float(m["predicted_iou"]), metrics=metrics, timings={}, total_ms=0.0)
        self.ui.session.accept(r, label=self.ui.compare.label.value,
                               prompt={"everything": {"point": m["point_coords"][0], "bbox": m["bbox"]}})

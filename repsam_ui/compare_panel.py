"""Compare tab: the models to compare, the masks as small columns here (mask over the RGB, predicted score, IoU /
boundary F1 against ground truth when the frame has labels, latency), SAM's three candidates of a single click, a
difference view of two models, and accepting a mask into the annotation session.

The segmentation itself and the large panels in the 3-D view belong to the tab's `Viewport`: this panel sets its
options, and the viewport hands it each result with the overlay it drew once (`show_results`).
"""

from __future__ import annotations

import cv2
import numpy as np
import viser

from repsam_ui.everything_panel import EverythingPanel
from repsam_ui.state import ModelResult
from repsam_ui.viewport import Viewport

__all__ = ["ComparePanel", "compose_columns", "upscale_note", "CANDIDATES"]

DEFAULT_KINDS = ("zero-shot", "lora", "repsam")
CANDIDATES = ("best", "2nd", "3rd")  # SAM's three masks of a single click, by predicted IoU
NO_DIFF = "(pick two models)"


def compose_columns(tiles: list[np.ndarray], titles: list[str], *, tile_width: int = 320, per_row: int = 3,
                    title_colors: list[tuple[int, int, int]] | None = None) -> np.ndarray:
    """One uint8[H, W, 3] image of the tiles side by side (wrapping after `per_row`), each with a title band."""
    if not tiles:
        return np.full((60, tile_width, 3), 245, np.uint8)
    h0, w0 = tiles[0].shape[:2]
    tw = min(tile_width, w0) if w0 >= tile_width else tile_width
    th = int(round(h0 * tw / w0))
    band = 22
    cells = []
    for i, (t, title) in enumerate(zip(tiles, titles)):
        interp = cv2.INTER_AREA if t.shape[1] > tw else cv2.INTER_NEAREST
        img = cv2.resize(t, (tw, th), interpolation=interp)
        head = np.full((band, tw, 3), 32, np.uint8)
        c = (title_colors or [(255, 255, 255)] * len(tiles))[i]
        head[:, :5] = c
        cv2.putText(head, title[:40], (9, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        cells.append(np.concatenate([head, img], axis=0))
    rows = []
    for r in range(0, len(cells), per_row):
        row = cells[r:r + per_row]
        row += [np.full_like(cells[0], 255)] * (min(per_row, len(cells)) - len(row))
        gap = np.full((row[0].shape[0], 4, 3), 255, np.uint8)
        parts = []
        for k, c in enumerate(row):
            parts += [c] if k == 0 else [gap, c]
        rows.append(np.concatenate(parts, axis=1))
    vgap = np.full((4, rows[0].shape[1], 3), 255, np.uint8)
    out = [rows[0]]
    for r in rows[1:]:
        out += [vgap, r]
    return np.concatenate(out, axis=0)


def upscale_note(results: dict[str, ModelResult]) -> str:
    """One line saying how each model's mask was upscaled to the frame (edge-aware filter or bilinear)."""
    kinds = {r.upscale for r in results.values()}
    if kinds == {"guided"}:
        return "_Masks: edge-aware (colour-guided filter)._"
    if kinds == {"bilinear"}:
        return "_Masks: bilinear upscale (SAM's own)._"
    by = lambda k: ", ".join(r.label for r in results.values() if r.upscale == k)  # noqa: E731
    return f"_Masks: edge-aware for {by('guided')}; bilinear for {by('bilinear')}._"


def _fmt(v, spec: str = ".3f") -> str:
    return "–" if v is None else format(v, spec)


class ComparePanel:
    """Model checkboxes, the side-by-side masks, the metrics table and the accept controls of one tab."""

    def __init__(self, ui, tab: viser.GuiTabHandle, viewport: Viewport) -> None:
        self.ui = ui
        self.client = ui.client
        self.state = ui.state
        self.engine = ui.engine
        self.viewport = viewport
        self.checks: dict[str, viser.GuiCheckboxHandle] = {}
        gui = self.client.gui
        with tab:
            self.models_folder = gui.add_folder("Models")
            self.in_viewport = gui.add_checkbox(
                "Compare in viewport", initial_value=True,
                hint="show every model's mask as a large labelled panel in the 3-D view (with the ground truth); "
                     "untick to look at the point cloud")
            self.refine = gui.add_checkbox(
                "Edge-aware masks", initial_value=True,
                hint="masks follow the frame's colour edges (a guided filter, for sam-tiny and its fine-tunes, whose "
                     "mask grid is coarse); untick for SAM's plain bilinear upscale of the same logits")
            self.segment_btn = gui.add_button("Segment again", hint="re-run every selected model on the prompt")
            self.status = gui.add_markdown("Click the point cloud or the image (Scene tab) to segment.")
            with gui.add_folder("Candidates of a single click"):
                self.candidate = gui.add_dropdown("Show", options=CANDIDATES, initial_value="best",
                                                  hint="SAM proposes three masks for one click; step through them")
                self.next_btn = gui.add_button("Next candidate", hint="the next of the three masks of every model")
            with gui.add_folder("Difference", expand_by_default=False):
                self.diff_on = gui.add_checkbox("Show difference", initial_value=False,
                                                hint="a panel colouring where model A and model B disagree")
                self.diff_a = gui.add_dropdown("Model A", options=[NO_DIFF])
                self.diff_b = gui.add_dropdown("Model B", options=[NO_DIFF])
            self.image = gui.add_image(compose_columns([], []), label="Masks", format="jpeg", jpeg_quality=88)
            self.table = gui.add_markdown("")
            with gui.add_folder("Accept into session"):
                self.label = gui.add_text("Class label", initial_value="object")
                self.accept_from = gui.add_dropdown("Mask from", options=["(no masks yet)"])
                self.accept_btn = gui.add_button("Accept mask", color="green")
            self.everything = EverythingPanel(self.ui, gui)
        self.segment_btn.on_click(lambda _: viewport.segment())
        self.refine.on_update(lambda _: self._refine_changed())
        self.accept_btn.on_click(lambda _: self._accept())
        self.in_viewport.on_update(lambda _: self._options_changed())
        self.candidate.on_update(lambda _: self._candidate_changed())
        self.next_btn.on_click(lambda _: self.step_candidate(1))
        for h in (self.diff_on, self.diff_a, self.diff_b):
            h.on_update(lambda _: self._options_changed())
        self.sync_models()

    # -- model list ---------------------------------------------------------------------------------------
    def sync_models(self) -> list[str]:
        """Add a checkbox for every model the engine offers that has none yet (new fine-tunes appear here)."""
        infos = self.ui.studio.models()
        first = not self.checks
        new = []
        with self.models_folder:
            for m in infos:
                if m.name in self.checks:
                    continue
                label = m.label
                if not m.pretrained and "random" not in label.lower():
                    label += " [not pretrained]"
                on = (m.kind in DEFAULT_KINDS and len(self.checks) < 6) if first else False
                cb = self.client.gui.add_checkbox(label, initial_value=on, hint=m.description or None)
                cb.on_update(lambda _: self._selection_changed())
                self.checks[m.name] = cb
                new.append(m.name)
        if first and not any(cb.value for cb in self.checks.values()) and self.checks:
            next(iter(self.checks.values())).value = True
        self._selection_changed(rerun=False)
        return new

    def select(self, name: str, on: bool = True) -> None:
        """Tick or untick a model's checkbox (as a user would)."""
        self.checks[name].value = on

    def _selection_changed(self, *, rerun: bool = True) -> None:
        sel = [n for n, cb in self.checks.items() if cb.value]
        with self.state.lock:
            changed = sel != self.state.selected_models
            self.state.selected_models = sel
        if self.ui.scene is not None:
            self.ui.scene.set_mask_options(sel)
        self.everything.set_models(sel)
        opts = sel if len(sel) >= 2 else [NO_DIFF]
        for dd, k in ((self.diff_a, 0), (self.diff_b, 1)):
            if tuple(dd.options) != tuple(opts):
                dd.options = opts
                dd.value = opts[min(k, len(opts) - 1)]
        if changed and rerun:
            self.ui.prefetch_frame()  # newly ticked models embed the frame in the background
        if rerun and self.state.prompt is not None and not self.state.prompt.is_empty:
            self.viewport.segment()

    def _refine_changed(self) -> None:
        self.state.refine = bool(self.refine.value)
        self._selection_changed()

    def _options_changed(self) -> None:
        a, b = self.diff_a.value, self.diff_b.value
        with self.state.lock:
            self.state.in_viewport = bool(self.in_viewport.value)
            self.state.diff_pair = (a, b) if self.diff_on.value and a != b and NO_DIFF not in (a, b) else None
        if self.state.results or self.viewport.panels.shown:
            self.ui.background(self.viewport.redraw, "compare view")

    # -- candidates ---------------------------------------------------------------------------------------
    def step_candidate(self, step: int = 1) -> None:
        """Show the next (or previous) of SAM's three candidates of a single click, for every model."""
        i = CANDIDATES.index(self.candidate.value) if self.candidate.value in CANDIDATES else 0
        self.candidate.value = CANDIDATES[(i + step) % len(CANDIDATES)]

    def _candidate_changed(self) -> None:
        rank = CANDIDATES.index(self.candidate.value) if self.candidate.value in CANDIDATES else 0
        self.ui.background(lambda: self.viewport.show_candidate(rank), "show candidate")

    def reset_candidate(self) -> None:
        """Back to SAM's best candidate (new masks of a new prompt)."""
        if self.candidate.value != "best":
            self.candidate.value = "best"

    # -- display ------------------------------------------------------------------------------------------
    def show_results(self, results: dict[str, ModelResult], overlays: dict[str, np.ndarray]) -> None:
        """The columns (each model's overlay, as drawn once by the viewport), the metrics table and the accept
        picker for `results` (none: the empty state)."""
        if not results:
            self.image.image = compose_columns([], [])
            self.table.content = ""
            self.status.content = "Click the point cloud or the image (Scene tab) to segment."
            self.accept_from.options = ["(no masks yet)"]
            return
        names = list(results)
        self.image.image = compose_columns([overlays[n] for n in names], [results[n].label for n in names],
                                           title_colors=[self.ui.model_color(n) for n in names])
        labelled = any(r.metrics for r in results.values())
        head = "| model | score | IoU | BF1 | ms |\n|---|---|---|---|---|\n" if labelled else \
            "| model | score | ms |\n|---|---|---|\n"
        rows = []
        for r in results.values():
            hit = " (cached)" if r.timings.get("cache_hit") else ""
            ms = f"{r.total_ms:.0f}{hit}"
            if labelled:
                m = r.metrics or {}
                rows.append(f"| {r.label} | {_fmt(r.score, '.2f')} | {_fmt(m.get('iou'))} | "
                            f"{_fmt(m.get('boundary_f1'))} | {ms} |")
            else:
                rows.append(f"| {r.label} | {_fmt(r.score, '.2f')} | {ms} |")
        note = "" if labelled else "\n\n_This frame has no ground-truth labels: IoU and boundary F1 need them._"
        k = max(r.candidates for r in results.values())
        cand = f"\n\nShowing the **{self.candidate.value}** of {k} candidates." if k > 1 else ""
        self.table.content = head + "\n".join(rows) + note + cand + "\n\n" + upscale_note(results)
        prompt = self.state.prompt
        self.status.content = f"Prompt: {prompt.describe() if prompt else ''}"
        self.accept_from.options = names
        if self.accept_from.value not in names:
            self.accept_from.value = names[0]

    # -- accepting ----------------------------------------------------------------------------------------
    def _accept(self) -> None:
        name = self.accept_from.value
        with self.state.lock:
            r = self.state.results.get(name)
            prompt = self.state.prompt.to_dict() if self.state.prompt is not None else None
        if r is None:
            self.ui.notify_info("Nothing to accept", "Segment something first: click the object in the Scene tab.")
            return
        self.ui.session.accept(r, label=self.label.value, prompt=prompt)

    def accept(self) -> None:
        """Accept the chosen model's mask into the session (the button; also for tests and scripts)."""
        self._accept()

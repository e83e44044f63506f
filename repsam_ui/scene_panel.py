"""Scene tab: dataset and frame pickers, the point cloud (coloured by RGB / depth / GT / masks / disagreement),
the camera frustum, the clickable RGB image beside the cloud, and the prompt tools (points, box, undo, clear).

This panel holds the tab's controls and loads frames; the 3-D view itself (the nodes, picking, the masks) is
the tab's `Viewport`, which this panel only calls. The full-resolution cloud stays on the server
(`ClientState.cloud`) for picking; the browser gets at most `max_display_points` of it. Loads run on the tab's
`LatestRunner`, so callbacks return at once.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import viser

from repsam_ui.state import Cloud
from repsam_ui.viewport import CAMERA_WXYZ, Viewport

__all__ = ["ScenePanel", "CAMERA_WXYZ", "COLOR_MODES"]

COLOR_MODES = ("RGB", "Depth", "Ground truth", "Model mask", "Disagreement", "Everything")


class ScenePanel:
    """Builds the Scene tab for one client: its pickers and prompt tools drive the tab's `Viewport`."""

    def __init__(self, ui, tab: viser.GuiTabHandle, viewport: Viewport) -> None:
        self.ui = ui
        self.client = ui.client
        self.state = ui.state
        self.engine = ui.engine
        self.viewport = viewport
        gui = self.client.gui
        with tab:
            with gui.add_folder("Dataset"):
                names = [d.name for d in ui.studio.datasets()]
                # start on a robotic RGB-D domain (the natural source domain has no depth to show)
                first = next((n for n in names if not n.rstrip("/").endswith("natural")), names[0] if names else None)
                self.dataset = gui.add_dropdown("Dataset", options=names or ["(none found)"],
                                                initial_value=first or "(none found)",
                                                hint="datasets found under the data root")
                self.path = gui.add_text("Path", initial_value="", hint="any folder under the data root")
                self.open_btn = gui.add_button("Open path", icon=None)
                self.frame = gui.add_slider("Frame", min=0, max=1, step=1, initial_value=0, disabled=True)
                self.info = gui.add_markdown("_no frame loaded_")
            with gui.add_folder("View"):
                self.color = gui.add_dropdown("Colour by", options=COLOR_MODES, initial_value="RGB")
                self.mask_of = gui.add_dropdown("Mask of", options=["(none)"], initial_value="(none)")
                self.point_size = gui.add_slider("Point size", min=0.2, max=4.0, step=0.1, initial_value=1.0)
            with gui.add_folder("Prompts"):
                self.mode = gui.add_button_group("Click adds", options=("positive", "negative"))
                self.prompt_info = gui.add_markdown(
                    "Click the cloud or the image: **positive** point; **Alt+click**: negative; "
                    "**Shift+drag**: box.")
                self.undo_btn = gui.add_button("Undo")
                self.clear_btn = gui.add_button("Clear prompts")
        self._wire()

    def start(self) -> None:
        """Load the first dataset found (called once every panel of the tab exists)."""
        if self.dataset.value != "(none found)":
            self.open(self.dataset.value, 0)

    # -- wiring -------------------------------------------------------------------------------------------
    def _wire(self) -> None:
        vp = self.viewport
        self.dataset.on_update(lambda _: self.open(self.dataset.value, 0))
        self.open_btn.on_click(lambda _: self.open(self.path.value.strip(), 0))
        self.frame.on_update(lambda _: self._frame_changed())
        self.color.on_update(lambda _: vp.set_color_mode(self.color.value, mask_model=self.state.mask_model))
        self.mask_of.on_update(lambda _: vp.set_color_mode(
            self.state.color_mode, mask_model=None if self.mask_of.value == "(none)" else self.mask_of.value))
        self.point_size.on_update(lambda _: vp.set_point_scale(self.point_size.value))
        self.mode.on_click(lambda _: setattr(self.state, "click_positive", self.mode.value != "negative"))
        self.undo_btn.on_click(lambda _: self.undo())
        self.clear_btn.on_click(lambda _: self.clear())

    def _frame_changed(self) -> None:
        if self.state.dataset is not None and int(self.frame.value) != self.state.frame_index:
            self.open(self.state.dataset, int(self.frame.value))

    # -- loading ------------------------------------------------------------------------------------------
    def open(self, dataset: str, index: int) -> None:
        """Load frame `index` of `dataset` (a data-root relative or absolute path) in the background."""
        if not dataset or dataset == "(none found)":
            self.ui.notify_error(ValueError("type a dataset folder under the data root, then press Open path"))
            return
        t0 = time.perf_counter()
        self.ui.runner.submit(lambda: self._load(dataset, index, t0))

    def open_with_prompt(self, dataset: str, index: int, *, point: list[float] | None = None,
                         box: list[float] | None = None) -> None:
        """Load frame `index` of `dataset` and prompt it with one positive point (x, y) or an XYXY box: the
        compared models segment it at once (the Failures tab opens an instance this way)."""
        t0 = time.perf_counter()

        def work() -> None:
            self._load(dataset, index, t0)
            if box is not None:
                self.viewport.edit_prompt(lambda p: p.set_box(tuple(float(v) for v in box)))
            elif point is not None:
                self.viewport.add_point(float(point[0]), float(point[1]), positive=True)
        self.ui.runner.submit(work)

    def replay_clicks(self, dataset: str, index: int, clicks: list[list[float]], *, pause_s: float = 0.5,
                      timeout_s: float = 120.0) -> None:
        """Load frame `index` of `dataset` and replay a click record's clicks ([x, y, label] pixels) one at a time:
        each waits for the compared models' masks of the previous one, so every model refines its previous mask
        (the click protocol's own path) and the viewer sees the mask after every click."""
        t0 = time.perf_counter()

        def work() -> None:
            self._load(dataset, index, t0)
            for k, (x, y, label) in enumerate(clicks):
                self.viewport.add_point(float(x), float(y), positive=bool(label))
                deadline = time.monotonic() + timeout_s
                while self.state.results_for != self.state.prompt_gen and time.monotonic() < deadline:
                    time.sleep(0.02)
                self.ui.events.record(self.client.client_id, "replay_click", k=k + 1, x=float(x), y=float(y),
                                      positive=bool(label))
                time.sleep(pause_s)
        self.ui.runner.submit(work)

    def _load(self, dataset: str, index: int, t0: float) -> None:
        eng = self.engine
        path = eng.resolve_data_path(dataset)  # PathOutsideRootError -> notification
        ds = eng.open_dataset(path)
        n = len(ds)
        if n == 0:
            raise ValueError(f"the dataset {dataset} has no frames in this split; pick another one")
        index = int(min(max(index, 0), n - 1))
        frame = eng.frame(ds, index)
        t_frame = time.perf_counter()
        points, cols, pixels = eng.point_cloud(frame)
        limit = self.ui.studio.config.max_display_points
        display = np.arange(len(points)) if len(points) <= limit else \
            np.linspace(0, len(points) - 1, limit).astype(np.int64)
        name = self._dataset_key(path)
        with self.state.lock:
            self.state.dataset = name
            self.state.n_frames = n
            self.state.frame_index = index
            self.state.frame = frame
            self.state.cloud = Cloud(points, cols, pixels, display)
            self.state.frame_gen += 1
            self.state.reset_prompt()
            self.state.everything, self.state.everything_model = [], None
        first = self.viewport.points_handle is None
        self.viewport.show_frame()
        t_sent = time.perf_counter()
        if self.frame.max != max(n - 1, 1):
            self.frame.max = max(n - 1, 1)
        self.frame.disabled = n <= 1
        if int(self.frame.value) != index:
            self.frame.value = index
        h, w = frame.rgb.shape[:2]
        labelled = int(frame.instances.max()) > 0
        stamp = f" · t = {frame.meta['time_s']:.3f} s" if "time_s" in frame.meta else ""  # recordings
        if "gap_before_s" in frame.meta:
            stamp += f" (after a {frame.meta['gap_before_s']:.2f} s gap)"
        self.info.content = (f"**{name}** · frame {index + 1}/{n} · `{frame.meta.get('frame_id', index)}`{stamp}  \n"
                             f"{w}×{h} px · {len(points):,} points ({len(display):,} shown) · "
                             f"{'ground truth: %d objects' % len(np.unique(frame.instances[frame.instances > 0])) if labelled else 'no labels'}"
                             + (f"  \n{frame.meta['pairing']}" if "pairing" in frame.meta else ""))
        if first:
            self.viewport.frame_camera()
        self.ui.on_frame_loaded()
        self.ui.events.record(self.client.client_id, "cloud_sent", dataset=name, index=index,
                              points=len(points), shown=len(display),
                              load_ms=(t_frame - t0) * 1000, total_ms=(t_sent - t0) * 1000)

    def _dataset_key(self, path: Path) -> str:
        root = Path(self.engine.config.data_root).resolve()
        try:
            return str(path.relative_to(root))
        except ValueError:
            return str(path)

    def set_mask_options(self, names: list[str]) -> None:
        opts = ["(none)", *names]
        if tuple(self.mask_of.options) != tuple(opts):
            self.mask_of.options = opts
            if self.mask_of.value not in opts:
                self.mask_of.value = "(none)"

    def say(self, text: str) -> None:
        """One line under the prompt tools (the prompt, or why a click added nothing)."""
        self.prompt_info.content = text

    def show_color_mode(self, mode: str) -> None:
        """Show `mode` in the "Colour by" picker (when the colouring was changed from elsewhere)."""
        if self.color.value != mode:
            self.color.value = mode

    # -- prompts ------------------------------------------------------------------------------------------
    def undo(self) -> None:
        """Undo the last prompt edit and re-segment."""
        self.viewport.edit_prompt(lambda p: p.undo())

    def clear(self) -> None:
        """Remove every prompt point and the box."""
        self.viewport.edit_prompt(lambda p: p.clear())

"""Scene tab: dataset and frame pickers, the point cloud (coloured by RGB / depth / GT / masks / disagreement),
the camera frustum, the clickable RGB image beside the cloud, and the prompt tools (points, box, undo, clear).

The full-resolution cloud stays on the server (`ClientState.cloud`) for picking; the browser gets at most
`max_display_points` of it. Loads run on the tab's `LatestRunner`, so callbacks return at once.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from repsam_ui import colors, picking

__all__ = ["ScenePanel", "CAMERA_WXYZ", "COLOR_MODES"]

# /rgbd_cam pose: the OpenCV camera frame (+z forward, +y down) turned into a z-up world (Rx(-90 deg)).
CAMERA_WXYZ = (float(np.cos(-np.pi / 4)), float(np.sin(-np.pi / 4)), 0.0, 0.0)
CAMERA_POS = (0.0, 0.0, 0.0)
IMAGE_WXYZ = (1.0, 0.0, 0.0, 0.0)  # viser scene images are drawn x right, y down: same axes as the camera frame
COLOR_MODES = ("RGB", "Depth", "Ground truth", "Model mask", "Disagreement", "Everything")


class ScenePanel:
    """Builds the Scene tab for one client and keeps its 3-D view in sync with the client's state."""

    def __init__(self, ui, tab) -> None:
        self.ui = ui
        self.client = ui.client
        self.state = ui.state
        self.engine = ui.engine
        self._image_pose: tuple[tuple, tuple, float, float] | None = None  # wxyz, pos, render w, h (in cam frame)
        self._points_handle = None
        self._image_handle = None
        self._color_key = None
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
        self.dataset.on_update(lambda _: self.open(self.dataset.value, 0))
        self.open_btn.on_click(lambda _: self.open(self.path.value.strip(), 0))
        self.frame.on_update(lambda _: self._frame_changed())
        self.color.on_update(lambda _: self._set_color_mode(self.color.value))
        self.mask_of.on_update(lambda _: self._set_mask_model(self.mask_of.value))
        self.point_size.on_update(lambda _: self._apply_point_size())
        self.undo_btn.on_click(lambda _: self.undo())
        self.clear_btn.on_click(lambda _: self.clear())
        scene = self.client.scene
        scene.on_click()(lambda ev: self._scene_click(ev, positive=self.mode.value != "negative"))
        scene.on_click(modifier="alt")(lambda ev: self._scene_click(ev, positive=False))
        scene.on_rect_select(modifier="shift")(self._rect_select)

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
                self._edit_prompt(lambda p: p.set_box(tuple(float(v) for v in box)))
            elif point is not None:
                self._edit_prompt(lambda p: p.add_point(float(point[0]), float(point[1]), positive=True))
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
                self.add_point(float(x), float(y), positive=bool(label))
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
        from repsam_ui.state import Cloud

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
        first = self._points_handle is None
        self._send_scene(frame)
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
            self.frame_camera()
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

    def _send_scene(self, frame) -> None:
        scene = self.client.scene
        K = frame.intrinsics
        h, w = frame.rgb.shape[:2]
        cloud = self.state.cloud
        scene.add_frame("/rgbd_cam", wxyz=CAMERA_WXYZ, position=CAMERA_POS, show_axes=False)
        pts = cloud.points[cloud.display]
        self._color_key = (self.state.color_mode, self.state.frame_gen, None, None) \
            if self.state.color_mode not in ("Model mask", "Disagreement") else None
        self._points_handle = scene.add_point_cloud(
            "/rgbd_cam/points", points=pts, colors=self._colors(), point_size=self._point_size(),
            point_shape="rounded", precision="float32")
        zs = cloud.points[:, 2]
        zm = float(np.median(zs)) if len(zs) else 1.0
        fov = 2 * np.arctan(h / (2 * K.fy))
        scene.add_camera_frustum("/rgbd_cam/frustum", fov=float(fov), aspect=w / h, scale=0.2 * zm,
                                 color=(255, 255, 255), thickness=0.002 * zm)
        rw, rh = w * zm / K.fx, h * zm / K.fy
        xs = cloud.points[:, 0]
        x_left = float(np.percentile(xs, 1)) if len(xs) else -rw / 2
        pos = (x_left - 0.08 * rw - rw / 2, float((h / 2 - K.cy) * zm / K.fy), zm)
        self._image_pose = (IMAGE_WXYZ, pos, rw, rh)
        self._image_handle = scene.add_image("/rgbd_cam/image", self._image_pixels(), rw, rh, wxyz=IMAGE_WXYZ,
                                             position=pos, format="jpeg", jpeg_quality=90)
        x_right = float(np.percentile(xs, 99)) if len(xs) else rw / 2
        y_top = float(np.percentile(cloud.points[:, 1], 1)) if len(xs) else -rh / 2
        self.ui.compare.view.set_anchor((x_left - 0.08 * rw - rw + x_right) / 2, min(y_top, pos[1] - rh / 2), zm, rw)
        self._image_handle.on_click(lambda ev: self._image_click(ev, positive=self.mode.value != "negative"))
        self._image_handle.on_click(modifier="alt")(lambda ev: self._image_click(ev, positive=False))

    def frame_camera(self) -> None:
        """Point this client's viewer at the cloud and the image beside it."""
        if self._image_pose is None:
            return
        _, pos, rw, _ = self._image_pose
        zm = pos[2]
        R = picking.quat_to_matrix(CAMERA_WXYZ)
        cloud = self.state.cloud
        x_right = float(np.percentile(cloud.points[:, 0], 99)) if cloud.n else rw / 2
        left, right = pos[0] - rw / 2, x_right
        centre = (left + right) / 2
        span = right - left
        mid = np.array([centre + 0.25 * span, pos[1], zm])  # content sits left of the GUI panel
        eye = np.array([mid[0] - 0.05 * span, pos[1] - 0.32 * span, zm - 0.9 * span])  # from a little above
        picking.aim_camera(self.client, R, eye, mid)

    # -- colours ------------------------------------------------------------------------------------------
    def _point_size(self) -> float:
        f = self.state.frame
        cloud = self.state.cloud
        if f is None or cloud is None or cloud.n == 0:
            return 0.005
        zm = float(np.median(cloud.points[:, 2]))
        spacing = zm / f.intrinsics.fx * np.sqrt(max(cloud.n / max(len(cloud.display), 1), 1.0))
        return float(1.6 * spacing * self.point_size.value)

    def _apply_point_size(self) -> None:
        if self._points_handle is not None:
            self._points_handle.point_size = self._point_size()

    def _set_color_mode(self, mode: str) -> None:
        self.state.color_mode = mode
        self.refresh_colors()

    def _set_mask_model(self, name: str) -> None:
        self.state.mask_model = None if name == "(none)" else name
        self.refresh_colors()
        self.refresh_image()

    def _colors(self) -> np.ndarray:
        """uint8[M, 3] colours of the displayed points for the current colour mode."""
        st = self.state
        cloud, frame = st.cloud, st.frame
        d = cloud.display
        px = cloud.pixels[d]
        base = cloud.colors[d]
        mode = st.color_mode
        if mode == "Depth":
            return colors.colorize_depth(cloud.points[d, 2])
        if mode == "Ground truth":
            return colors.colorize_instances(frame.instances[px[:, 1], px[:, 0]])
        if mode == "Model mask":
            out = base
            names = [st.mask_model] if st.mask_model in st.results else list(st.results)
            out = (base.astype(np.float32) * 0.7).astype(np.uint8) if names else base
            for name in names:
                r = st.results[name]
                inside = r.mask[px[:, 1], px[:, 0]]
                out = np.where(inside[:, None], colors.colorize_mask(base, inside, self.ui.model_color(name)), out)
            return out
        if mode == "Everything":  # "segment everything": one colour per mask, the best-ranked on top
            ids = np.zeros(len(d), np.int32)
            for k in range(len(st.everything) - 1, -1, -1):
                ids[st.everything[k]["segmentation"][px[:, 1], px[:, 0]]] = k + 1
            return np.where((ids > 0)[:, None], colors.colorize_instances(ids), base)
        if mode == "Disagreement":
            votes = np.zeros(len(d), np.int32)
            for r in st.results.values():
                votes += r.mask[px[:, 1], px[:, 0]]
            return colors.colorize_disagreement(base, votes, len(st.results))
        return base

    def refresh_colors(self) -> None:
        """Recolour the displayed points (after a mode change or new masks); unchanged colours are not resent."""
        with self.state.lock:
            st = self.state
            if self._points_handle is None or st.cloud is None:
                return
            masks = st.color_mode in ("Model mask", "Disagreement")
            key = (st.color_mode, st.frame_gen, st.mask_model if masks else None,
                   tuple((n, id(r)) for n, r in st.results.items()) if masks else None,
                   id(st.everything) if st.color_mode == "Everything" else None)
            if key == self._color_key:
                return
            self._color_key = key
            self._points_handle.colors = self._colors()
        self.ui.events.record(self.client.client_id, "colors", mode=st.color_mode)

    def _image_pixels(self) -> np.ndarray:
        st = self.state
        img = st.frame.rgb
        if st.color_mode == "Everything" and st.everything:
            ids = np.zeros(img.shape[:2], np.int32)
            for k in range(len(st.everything) - 1, -1, -1):
                ids[st.everything[k]["segmentation"]] = k + 1
            pal = colors.colorize_instances(ids.ravel()).reshape(img.shape)
            return np.where((ids > 0)[..., None], (0.45 * img + 0.55 * pal).astype(np.uint8), img)
        names = [st.mask_model] if st.mask_model in st.results else list(st.results)[:1]
        for name in names:
            img = colors.overlay_mask(img, st.results[name].mask, self.ui.model_color(name), alpha=0.45)
        if st.prompt is not None:
            pts, lab, box = st.prompt.arrays()
            img = colors.draw_prompt(img, pts, lab, box)
        return img

    def refresh_image(self) -> None:
        """Redraw the scene image (mask overlay and prompt markers)."""
        with self.state.lock:
            if self._image_handle is not None and self.state.frame is not None:
                self._image_handle.image = self._image_pixels()

    def set_mask_options(self, names: list[str]) -> None:
        opts = ["(none)", *names]
        if tuple(self.mask_of.options) != tuple(opts):
            self.mask_of.options = opts
            if self.mask_of.value not in opts:
                self.mask_of.value = "(none)"

    # -- prompts ------------------------------------------------------------------------------------------
    def undo(self) -> None:
        """Undo the last prompt edit and re-segment."""
        self._edit_prompt(lambda p: p.undo())

    def clear(self) -> None:
        """Remove every prompt point and the box."""
        self._edit_prompt(lambda p: p.clear())

    def _edit_prompt(self, edit, *, corrective: bool = False) -> None:
        t0 = time.perf_counter()
        with self.state.lock:
            if self.state.prompt is None:
                self.ui.notify_error(ValueError("load a frame first (Scene tab, Dataset)"))
                return
            changed = edit(self.state.prompt)
            if changed is False:
                return
            self.state.prompt_gen += 1
        self.prompt_info.content = f"Prompt: {self.state.prompt.describe()}"
        self.ui.events.record(self.client.client_id, "prompt", **self.state.prompt.to_dict())
        self.refresh_image()
        self.ui.on_prompt_changed(t0, corrective=corrective)

    def add_point(self, x: float, y: float, *, positive: bool) -> None:
        """Add a prompt point at pixel (x, y) and re-segment (a click after masks is a corrective click: each
        model refines its previous mask)."""
        self._edit_prompt(lambda p: p.add_point(x, y, positive=positive), corrective=True)
        self.ui.events.record(self.client.client_id, "click", x=x, y=y, positive=positive)

    def _scene_click(self, ev, *, positive: bool) -> None:
        cloud = self.state.cloud
        if cloud is None:
            return
        panel = self.ui.compare.view.pixel_at(ev.ray_origin, ev.ray_direction)
        if panel is not None:  # a click on a comparison panel is a click on that pixel of the frame
            self.ui.events.record(self.client.client_id, "scene_click", hit="panel", panel=panel[0])
            self.add_point(panel[1], panel[2], positive=positive)
            return
        o, d = picking.ray_to_local(ev.ray_origin, ev.ray_direction, CAMERA_WXYZ, CAMERA_POS)
        # image click first: a ray that hits the image plane inside the image is a 2-D click
        if self._image_pixel(ev.ray_origin, ev.ray_direction) is not None:
            self.ui.events.record(self.client.client_id, "scene_click", hit="image")
            return  # the image node's own on_click handles it
        i = picking.pick_point(cloud.points, o, d)
        self.ui.events.record(self.client.client_id, "scene_click", hit="none" if i is None else "point")
        if i is None:
            self.prompt_info.content = ("No point under that click: click on the point cloud or the image "
                                        f"(prompt: {self.state.prompt.describe() if self.state.prompt else 'none'})")
            return
        x, y = picking.pixel_of_point(cloud.pixels, i)
        self.add_point(x, y, positive=positive)

    def _image_pixel(self, origin, direction):
        if self._image_pose is None or self.state.frame is None:
            return None
        wxyz, pos, rw, rh = self._image_pose
        R_cam = picking.quat_to_matrix(CAMERA_WXYZ)
        R = R_cam @ picking.quat_to_matrix(wxyz)
        t = R_cam @ np.asarray(pos) + np.asarray(CAMERA_POS)
        hit = picking.ray_plane_hit(origin, direction, picking.matrix_to_quat(R), t)
        if hit is None:
            return None
        h, w = self.state.frame.rgb.shape[:2]
        return picking.image_hit_to_pixel(hit, rw, rh, w, h)

    def _image_click(self, ev, *, positive: bool) -> None:
        px = self._image_pixel(ev.ray_origin, ev.ray_direction)
        if px is not None:
            self.add_point(px[0], px[1], positive=positive)

    def _rect_select(self, ev) -> None:
        st = self.state
        if st.cloud is None:
            return
        cam = ev.client.camera
        R = picking.quat_to_matrix(CAMERA_WXYZ)
        pw = st.cloud.points.astype(np.float64) @ R.T + np.asarray(CAMERA_POS)
        h, w = st.frame.rgb.shape[:2]
        mask = picking.rect_to_pixels(pw, st.cloud.pixels, ev.screen_min, ev.screen_max, cam_wxyz=cam.wxyz,
                                      cam_position=cam.position, fov=cam.fov, aspect=cam.aspect, width=w, height=h)
        box = picking.mask_bbox(mask)
        if box is None:
            self.ui.notify_info("No points in the box", "Shift+drag a box over the object in the point cloud.")
            return
        self.ui.events.record(self.client.client_id, "box", box=box)
        self._edit_prompt(lambda p: p.set_box(box))

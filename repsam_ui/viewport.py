"""The 3-D view of one studio tab, and the one way a click goes through the studio.

A `Viewport` is owned by the tab's `ClientUI`. It holds the tab's scene nodes (the point cloud under `/rgbd_cam`,
its camera frustum, the clickable RGB image beside it, and the comparison panels under `/compare`), turns clicks
into prompt edits, runs the compared models, and draws their masks. Panels talk to each other only through it:
the Scene and Compare tabs call it, and it calls back `ScenePanel.say` / `set_mask_options` and
`ComparePanel.show_results` with what it has drawn.

A click (docs/studio.md, "How a click flows"): `on_click` (ray -> pixel) -> `edit_prompt` (submits to the tab's
`LatestRunner`) -> `_segment` (`Engine.segment(..., score=True)`) -> `_draw`: each mask is overlaid on the frame
once, and that one image is the scene image, the Compare tab's column tile and the viewport panel.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from functools import partial

import numpy as np
import viser

from repsam_ui import colors, picking
from repsam_ui.compare_view import DIFF, GT, CompareView, Panel, difference_image, panel_from_overlay, panel_image
from repsam_ui.prompts import PromptSet
from repsam_ui.state import ModelResult

__all__ = ["Viewport", "CAMERA_WXYZ", "CAMERA_POS", "MASK_MODES"]

# /rgbd_cam pose: the OpenCV camera frame (+z forward, +y down) turned into a z-up world (Rx(-90 deg)).
CAMERA_WXYZ = (float(np.cos(-np.pi / 4)), float(np.sin(-np.pi / 4)), 0.0, 0.0)
CAMERA_POS = (0.0, 0.0, 0.0)
IMAGE_WXYZ = (1.0, 0.0, 0.0, 0.0)  # viser scene images are drawn x right, y down: same axes as the camera frame
MASK_MODES = ("Model mask", "Disagreement")  # colour modes that depend on the masks
ALPHA = 0.45  # mask overlay opacity, the same in the scene image, the columns and the panels


def _fmt(v, spec: str = ".3f") -> str:
    return "–" if v is None else format(v, spec)


class Viewport:
    """The scene nodes, the prompt path and the drawn masks of one tab (nothing here is shared with other tabs)."""

    def __init__(self, ui, client: viser.ClientHandle) -> None:
        self.ui, self.client, self.state, self.engine, self.events = ui, client, ui.state, ui.engine, ui.events
        self.panels = CompareView(client, camera_wxyz=CAMERA_WXYZ, on_camera_back=self.frame_camera)
        self.image_pose: tuple[tuple, tuple, float, float] | None = None  # wxyz, position, render w, h (cam frame)
        self.points_handle: viser.PointCloudHandle | None = None
        self.image_handle: viser.ImageHandle | None = None
        self.point_scale = 1.0
        self._color_key: tuple | None = None
        self._bare: dict[str, np.ndarray] = {}  # model -> its mask overlaid on the frame (no prompt), drawn once
        scene = client.scene
        scene.on_click()(partial(self.on_click, positive=None))
        scene.on_click(modifier="alt")(partial(self.on_click, positive=False))
        scene.on_rect_select(modifier="shift")(self.on_rect_select)

    # -- scene nodes --------------------------------------------------------------------------------------
    def show_frame(self) -> None:
        """Send the current frame's cloud, frustum and image (and place the comparison panels above them)."""
        st, scene = self.state, self.client.scene
        frame, cloud = st.frame, st.cloud
        K = frame.intrinsics
        h, w = frame.rgb.shape[:2]
        self._bare = {}
        scene.add_frame("/rgbd_cam", wxyz=CAMERA_WXYZ, position=CAMERA_POS, show_axes=False)
        self._color_key = None if st.color_mode in MASK_MODES else self._colors_key()
        self.points_handle = scene.add_point_cloud(
            "/rgbd_cam/points", points=cloud.points[cloud.display], colors=self._colors(),
            point_size=self._point_size(), point_shape="rounded", precision="float32")
        zs, xs = cloud.points[:, 2], cloud.points[:, 0]
        zm = float(np.median(zs)) if len(zs) else 1.0
        fov = 2 * np.arctan(h / (2 * K.fy))
        scene.add_camera_frustum("/rgbd_cam/frustum", fov=float(fov), aspect=w / h, scale=0.2 * zm,
                                 color=(255, 255, 255), thickness=0.002 * zm)
        rw, rh = w * zm / K.fx, h * zm / K.fy
        x_left = float(np.percentile(xs, 1)) if len(xs) else -rw / 2
        pos = (x_left - 0.08 * rw - rw / 2, float((h / 2 - K.cy) * zm / K.fy), zm)
        self.image_pose = (IMAGE_WXYZ, pos, rw, rh)
        self.image_handle = scene.add_image("/rgbd_cam/image", self.scene_image(), rw, rh, wxyz=IMAGE_WXYZ,
                                            position=pos, format="jpeg", jpeg_quality=90)
        x_right = float(np.percentile(xs, 99)) if len(xs) else rw / 2
        y_top = float(np.percentile(cloud.points[:, 1], 1)) if len(xs) else -rh / 2
        self.panels.set_anchor((x_left - 0.08 * rw - rw + x_right) / 2, min(y_top, pos[1] - rh / 2), zm, rw)
        self.image_handle.on_click(partial(self._image_click, positive=None))
        self.image_handle.on_click(modifier="alt")(partial(self._image_click, positive=False))

    def frame_camera(self) -> None:
        """Point this tab's viewer at the cloud and the image beside it."""
        if self.image_pose is None:
            return
        _, pos, rw, _ = self.image_pose
        zm = pos[2]
        cloud = self.state.cloud
        x_right = float(np.percentile(cloud.points[:, 0], 99)) if cloud.n else rw / 2
        left = pos[0] - rw / 2
        span = x_right - left
        mid = np.array([(left + x_right) / 2 + 0.25 * span, pos[1], zm])  # content sits left of the GUI panel
        eye = np.array([mid[0] - 0.05 * span, pos[1] - 0.32 * span, zm - 0.9 * span])  # from a little above
        picking.aim_camera(self.client, picking.quat_to_matrix(CAMERA_WXYZ), eye, mid)

    def set_point_scale(self, scale: float) -> None:
        """Point size as a multiple of the cloud's own spacing."""
        self.point_scale = float(scale)
        if self.points_handle is not None:
            self.points_handle.point_size = self._point_size()

    def _point_size(self) -> float:
        f, cloud = self.state.frame, self.state.cloud
        if f is None or cloud is None or cloud.n == 0:
            return 0.005
        zm = float(np.median(cloud.points[:, 2]))
        spacing = zm / f.intrinsics.fx * np.sqrt(max(cloud.n / max(len(cloud.display), 1), 1.0))
        return float(1.6 * spacing * self.point_scale)

    def set_color_mode(self, mode: str, *, mask_model: str | None = None) -> None:
        """Colour the cloud by `mode` (`scene_panel.COLOR_MODES`); `mask_model` picks the "Model mask" shown."""
        self.state.color_mode = mode
        self.state.mask_model = mask_model
        self.recolor()
        self.refresh_image()
        if self.ui.scene is not None:
            self.ui.scene.show_color_mode(mode)

    def _colors_key(self) -> tuple:
        st = self.state
        masks = st.color_mode in MASK_MODES
        return (st.color_mode, st.frame_gen, st.mask_model if masks else None,
                tuple((n, id(r)) for n, r in st.results.items()) if masks else None,
                id(st.everything) if st.color_mode == "Everything" else None)

    def _colors(self) -> np.ndarray:
        """uint8[M, 3] colours of the displayed points for the current colour mode."""
        st = self.state
        cloud, frame = st.cloud, st.frame
        d = cloud.display
        px, base = cloud.pixels[d], cloud.colors[d]
        mode = st.color_mode
        if mode == "Depth":
            return colors.colorize_depth(cloud.points[d, 2])
        if mode == "Ground truth":
            return colors.colorize_instances(frame.instances[px[:, 1], px[:, 0]])
        if mode == "Model mask":
            names = [st.mask_model] if st.mask_model in st.results else list(st.results)
            out = (base.astype(np.float32) * 0.7).astype(np.uint8) if names else base
            for name in names:
                inside = st.results[name].mask[px[:, 1], px[:, 0]]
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

    def recolor(self) -> None:
        """Recolour the displayed points (after a mode change or new masks); unchanged colours are not resent."""
        with self.state.lock:
            if self.points_handle is None or self.state.cloud is None:
                return
            key = self._colors_key()
            if key == self._color_key:
                return
            self._color_key = key
            self.points_handle.colors = self._colors()
        self.events.record(self.client.client_id, "colors", mode=self.state.color_mode)

    def scene_image(self) -> np.ndarray:
        """The scene image: the frame with the shown model's overlay (drawn once, in `_draw`) and the prompt."""
        st = self.state
        img = st.frame.rgb
        if st.color_mode == "Everything" and st.everything:
            ids = np.zeros(img.shape[:2], np.int32)
            for k in range(len(st.everything) - 1, -1, -1):
                ids[st.everything[k]["segmentation"]] = k + 1
            pal = colors.colorize_instances(ids.ravel()).reshape(img.shape)
            img = np.where((ids > 0)[..., None], (0.45 * img + 0.55 * pal).astype(np.uint8), img)
        else:
            name = st.mask_model if st.mask_model in self._bare else next(iter(self._bare), None)
            if name is not None:
                img = self._bare[name]
        return self._with_prompt(img)

    def _with_prompt(self, img: np.ndarray) -> np.ndarray:
        p = self.state.prompt
        return img if p is None or p.is_empty else colors.draw_prompt(img, *p.arrays())

    def refresh_image(self) -> None:
        """Redraw the scene image (the shown mask and the prompt's markers)."""
        with self.state.lock:
            if self.image_handle is not None and self.state.frame is not None:
                self.image_handle.image = self.scene_image()

    # -- clicks -> prompt ---------------------------------------------------------------------------------
    def _positive(self, positive: bool | None) -> bool:
        return self.state.click_positive if positive is None else positive

    def on_click(self, ev: viser.SceneClickEvent, *, positive: bool | None) -> None:
        """A click in the 3-D view: on a comparison panel or the image it is that pixel; else the front-most
        cloud point along the ray. `positive` None: the Scene tab's "Click adds" choice."""
        cloud = self.state.cloud
        if cloud is None:
            return
        cid = self.client.client_id
        panel = self.panels.pixel_at(ev.ray_origin, ev.ray_direction)
        if panel is not None:  # a click on a comparison panel is a click on that pixel of the frame
            self.events.record(cid, "scene_click", hit="panel", panel=panel[0])
            x, y = panel[1], panel[2]
        elif self.image_pixel(ev.ray_origin, ev.ray_direction) is not None:
            self.events.record(cid, "scene_click", hit="image")
            return  # the image node's own on_click handles it
        else:
            o, d = picking.ray_to_local(ev.ray_origin, ev.ray_direction, CAMERA_WXYZ, CAMERA_POS)
            i = picking.pick_point(cloud.points, o, d)
            self.events.record(cid, "scene_click", hit="none" if i is None else "point")
            if i is None:
                p = self.state.prompt
                self.ui.scene.say("No point under that click: click on the point cloud or the image "
                                  f"(prompt: {p.describe() if p else 'none'})")
                return
            x, y = picking.pixel_of_point(cloud.pixels, i)
        positive = self._positive(positive)
        self.edit_prompt(lambda pr: pr.add_point(x, y, positive=positive), corrective=True,
                         click=(float(x), float(y), positive))

    def image_pixel(self, origin, direction) -> tuple[float, float] | None:
        """The (x, y) frame pixel where a world ray meets the scene image, or None."""
        if self.image_pose is None or self.state.frame is None:
            return None
        wxyz, pos, rw, rh = self.image_pose
        R_cam = picking.quat_to_matrix(CAMERA_WXYZ)
        R = R_cam @ picking.quat_to_matrix(wxyz)
        t = R_cam @ np.asarray(pos) + np.asarray(CAMERA_POS)
        hit = picking.ray_plane_hit(origin, direction, picking.matrix_to_quat(R), t)
        if hit is None:
            return None
        h, w = self.state.frame.rgb.shape[:2]
        return picking.image_hit_to_pixel(hit, rw, rh, w, h)

    def _image_click(self, ev: viser.SceneNodePointerEvent, *, positive: bool | None) -> None:
        px = self.image_pixel(ev.ray_origin, ev.ray_direction)
        if px is not None:
            self.add_point(px[0], px[1], positive=self._positive(positive))

    def on_rect_select(self, ev: viser.SceneRectSelectEvent) -> None:
        """Shift+drag: the tight box around the cloud points inside the screen rectangle becomes the box prompt."""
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
        self.events.record(self.client.client_id, "box", box=box)
        self.edit_prompt(lambda p: p.set_box(box))

    def add_point(self, x: float, y: float, *, positive: bool) -> None:
        """Add a prompt point at pixel (x, y) and re-segment (a click after masks is a corrective click: each
        model refines its previous mask)."""
        self.edit_prompt(lambda p: p.add_point(x, y, positive=positive), corrective=True, click=(x, y, positive))

    def edit_prompt(self, edit: Callable[[PromptSet], bool | None], *, corrective: bool = False,
                    click: tuple[float, float, bool] | None = None) -> None:
        """Apply `edit` to the prompt, redraw its markers and segment it in the background (`False` from
        `edit`: nothing changed). `click` (x, y, positive) is recorded as a "click" event."""
        t0 = time.perf_counter()
        with self.state.lock:
            if self.state.prompt is None:
                self.ui.notify_error(ValueError("load a frame first (Scene tab, Dataset)"))
                return
            if edit(self.state.prompt) is False:
                return
            self.state.prompt_gen += 1
            prompt = self.state.prompt
        self.ui.last_activity = time.monotonic()
        self.ui.scene.say(f"Prompt: {prompt.describe()}")
        self.events.record(self.client.client_id, "prompt", **prompt.to_dict())
        if click is not None:
            self.events.record(self.client.client_id, "click", x=click[0], y=click[1], positive=click[2])
        self.refresh_image()
        job = self._job(t0, corrective)
        if job is not None:
            self.ui.seg_runner.submit(job)

    # -- segmentation -------------------------------------------------------------------------------------
    def segment(self, t0: float | None = None, *, corrective: bool = False) -> None:
        """Segment the current prompt with every selected model, in the background."""
        job = self._job(time.perf_counter() if t0 is None else t0, corrective)
        if job is not None:
            self.ui.seg_runner.submit(job)

    def _job(self, t0: float, corrective: bool) -> Callable[[], None] | None:
        """The segmentation of the current prompt, to submit (None: nothing to segment).

        `corrective`: the prompt is the previous one plus a click; each model whose previous mask answers that
        previous prompt gets its low-res logits back as `mask_input`."""
        with self.state.lock:
            st = self.state
            if st.frame is None or st.prompt is None:
                return None
            gen, frame_gen, models, empty = st.prompt_gen, st.frame_gen, list(st.selected_models), st.prompt.is_empty
            frame = st.frame
            prompt = None if empty else st.prompt.to_prompt()
            refine_from = {n: r.logits for n, r in st.results.items() if r.logits is not None} \
                if corrective and st.results_for == gen - 1 else {}
        if empty:  # everything was undone or cleared: no masks any more
            self.clear_results()
            return None
        if not models:
            self.ui.notify_info("No model selected", "Tick at least one model in the Compare tab.")
            return None
        self.ui.compare.status.content = f"_segmenting with {len(models)} model(s)…_"
        return partial(self._segment, frame, prompt, models, gen, frame_gen, t0, refine_from)

    def _segment(self, frame, prompt, models: list[str], gen: int, frame_gen: int, t0: float,
                 refine_from: dict[str, np.ndarray]) -> None:
        if self.state.prompt_gen != gen:
            return  # a newer prompt is waiting
        t1 = time.perf_counter()
        preds = self.engine.segment(frame, prompt, models=models, multimask=True, refine=self.state.refine,
                                    mask_inputs=refine_from or None, score=True)
        t2 = time.perf_counter()
        with self.state.lock:
            if self.state.prompt_gen != gen or self.state.frame_gen != frame_gen:
                return
            results = self._results(preds, self.state.candidate_rank)
            self.state.predictions, self.state.results, self.state.results_for = preds, results, gen
        self.ui.last_activity = time.monotonic()
        self._draw(results)
        self.events.record(self.client.client_id, "masks", models=list(results), gen=gen,
                           click_to_mask_ms=(time.perf_counter() - t0) * 1000, segment_ms=(t2 - t1) * 1000,
                           corrective=sorted(refine_from), candidates={n: r.candidates for n, r in results.items()},
                           cache_hits={n: bool(r.timings.get("cache_hit")) for n, r in results.items()},
                           areas={n: int(r.mask.sum()) for n, r in results.items()},
                           ious={n: (r.metrics or {}).get("iou") for n, r in results.items()})

    def _results(self, preds: dict, rank: int) -> dict[str, ModelResult]:
        """One `ModelResult` per model: its `rank`-th best candidate (the best, unless the person stepped)."""
        infos = {m.name: m for m in self.ui.studio.models()}
        out: dict[str, ModelResult] = {}
        for name, p in preds.items():
            k = p.candidate(rank) if p.k > 1 else 0
            tm = dict(p.timings)
            out[name] = ModelResult(name, infos[name].label if name in infos else name, np.asarray(p.masks[k], bool),
                                    float(p.scores[k]), p.metrics[k] if p.metrics is not None else None, tm,
                                    float(tm.get("embed_ms", 0.0)) + float(tm.get("decode_ms", 0.0)),
                                    upscale=p.upscale, logits=np.asarray(p.low_res_logits[k]), candidate=k,
                                    candidates=p.k)
        return out

    def show_candidate(self, rank: int) -> None:
        """Show every model's `rank`-th best of SAM's candidates of a single click (0 = the best)."""
        with self.state.lock:
            self.state.candidate_rank = rank
            preds, gen = dict(self.state.predictions), self.state.results_for
        if not preds or not any(p.k > 1 for p in preds.values()):
            return
        results = self._results(preds, rank)
        with self.state.lock:
            if self.state.results_for != gen or self.state.predictions.keys() != preds.keys():
                return
            self.state.results = results
        self._draw(results)
        self.events.record(self.client.client_id, "candidate", rank=rank,
                           chosen={n: r.candidate for n, r in results.items()})

    def clear_results(self) -> None:
        """No masks (a new frame, or the prompt was cleared): empty columns, no viewport panels."""
        with self.state.lock:
            self.state.results, self.state.predictions = {}, {}
            self.state.results_for = self.state.prompt_gen
        self.ui.compare.reset_candidate()
        self._draw({})

    def redraw(self) -> None:
        """Draw the current results again (a display option changed)."""
        with self.state.lock:
            results = dict(self.state.results)
        self._draw(results)

    # -- drawing ------------------------------------------------------------------------------------------
    def _draw(self, results: dict[str, ModelResult]) -> None:
        """Overlay each model's mask once and show that image everywhere: scene image, columns, panels."""
        st = self.state
        frame = st.frame
        bare = {n: colors.overlay_mask(frame.rgb, r.mask, self.ui.model_color(n), alpha=ALPHA)
                for n, r in results.items()}
        with st.lock:
            self._bare = bare
        overlays = {n: self._with_prompt(img) for n, img in bare.items()}
        if self.ui.compare is not None:  # (None while the tab is still being built)
            self.ui.compare.show_results(results, overlays)
        self.recolor()
        self.refresh_image()
        if results and st.in_viewport:
            self.panels.show(self._panel_images(results, overlays), frame.rgb.shape[:2])
        else:
            self.panels.hide()
        self.events.record(self.client.client_id, "compare_view", panels=self.panels.keys)

    def _panel_images(self, results: dict[str, ModelResult], overlays: dict[str, np.ndarray]) -> list[Panel]:
        """The viewport panels: one per model (its overlay with a label band), the ground truth, the difference."""
        st = self.state
        frame = st.frame
        out = []
        for name, r in results.items():
            m = r.metrics or {}
            parts = [f"score {r.score:.2f}"]
            if r.metrics:
                parts += [f"IoU {_fmt(m.get('iou'))}", f"BF1 {_fmt(m.get('boundary_f1'))}"]
            if r.candidates > 1:
                parts.append(f"mask {st.candidate_rank + 1}/{r.candidates}")
            out.append(Panel(name, panel_from_overlay(overlays[name], self.ui.model_color(name),
                                                      title=r.label, detail=" · ".join(parts))))
        prompt = st.prompt.arrays() if st.prompt is not None and not st.prompt.is_empty else None
        inst = next((r.metrics["instance_id"] for r in results.values() if r.metrics), None)
        if inst is not None:
            gt = frame.instances == inst
            out.append(Panel(GT, panel_image(frame.rgb, gt, (255, 255, 255), title="ground truth",
                                             detail=f"instance {inst} · {int(gt.sum()):,} px", prompt=prompt)))
        if st.diff_pair is not None:
            a, b = st.diff_pair
            if a in results and b in results and a != b:
                out.append(Panel(DIFF, difference_image(frame.rgb, results[a].mask, results[b].mask,
                                                        self.ui.model_color(a), self.ui.model_color(b),
                                                        title=f"{results[a].label} vs {results[b].label}",
                                                        prompt=prompt)))
        return out

"""The comparison in the 3-D viewport: one large labelled image panel per compared model (mask overlay and
outline, the prompt's points and box, model, score, IoU, boundary F1), one for the ground truth when the frame
has it, and an optional "difference" panel of two chosen models.

Panels are this tab's own scene nodes under `/compare/<model>` (`/compare/ground-truth`, `/compare/difference`),
laid out in a grid above the point cloud; when they appear, the tab's camera turns to them, and when they go
(prompt cleared, view switched off) it turns back to the cloud. A click on a panel is a click on that pixel of the
frame (the tab's `Viewport` asks `pixel_at`). The image drawing is pure numpy / OpenCV (`panel_image`,
`difference_image`, `grid_shape`), tested without a server.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
import viser

from repsam_ui import colors, picking

__all__ = ["CompareView", "Panel", "panel_image", "difference_image", "grid_shape", "node_name", "GT", "DIFF"]

GT = "ground-truth"
DIFF = "difference"
MIN_PANEL_PX = 480  # panels of small frames are upscaled (nearest) so their labels stay legible
BAND = 0.17  # label band height as a fraction of the image height


def node_name(model: str) -> str:
    """The scene node of a model's panel: `/compare/<model>` (a '/' in a name would nest, so it becomes '_')."""
    return "/compare/" + model.replace("/", "_")


def grid_shape(n: int) -> tuple[int, int]:
    """(columns, rows) of `n` panels: one row up to 3, then two rows (4 -> 2x2, 5-6 -> 3x2, 7-8 -> 4x2)."""
    if n <= 3:
        return max(n, 1), 1
    return int(np.ceil(n / 2)), 2


def _scale(img: np.ndarray) -> np.ndarray:
    h, w = img.shape[:2]
    if w >= MIN_PANEL_PX:
        return img
    f = int(np.ceil(MIN_PANEL_PX / w))
    return cv2.resize(img, (w * f, h * f), interpolation=cv2.INTER_NEAREST)


def _band(width: int, height: int, title: str, detail: str, color) -> np.ndarray:
    band = np.full((height, width, 3), 28, np.uint8)
    band[:, : max(6, width // 60)] = color
    scale = height / 52.0
    x0 = max(6, width // 60) + int(10 * scale)
    cv2.putText(band, title[:48], (x0, int(height * 0.45)), cv2.FONT_HERSHEY_SIMPLEX, 0.75 * scale,
                (255, 255, 255), max(1, int(round(1.6 * scale))), cv2.LINE_AA)
    cv2.putText(band, detail[:64], (x0, int(height * 0.85)), cv2.FONT_HERSHEY_SIMPLEX, 0.6 * scale,
                (215, 215, 215), max(1, int(round(1.2 * scale))), cv2.LINE_AA)
    return band


def _with_prompt(img: np.ndarray, prompt, f: int) -> np.ndarray:
    if prompt is None:
        return img
    pts, lab, box = prompt
    return colors.draw_prompt(img, np.asarray(pts, np.float64) * f + (f - 1) / 2, lab,
                              None if box is None else np.asarray(box, np.float64) * f,
                              radius=max(4, round(min(img.shape[:2]) / 55)))


def panel_from_overlay(overlay: np.ndarray, color, *, title: str, detail: str = "") -> np.ndarray:
    """uint8[H' + band, W', 3]: an already drawn frame image (a mask overlay with the prompt, as the scene image
    and the Compare tab's columns show it) with a label band on top; small frames are upscaled (nearest)."""
    out = _scale(np.asarray(overlay))
    band = _band(out.shape[1], int(round(BAND * out.shape[0])), title, detail, color)
    return np.concatenate([band, out], axis=0)


def panel_image(rgb: np.ndarray, mask: np.ndarray | None, color, *, title: str, detail: str = "",
                prompt=None) -> np.ndarray:
    """uint8[H' + band, W', 3]: the frame with `mask` (translucent, outlined) in `color`, the prompt (points
    (x, y) pixels, labels, XYXY box, or None) and a label band on top; small frames are upscaled."""
    img = colors.overlay_mask(rgb, mask, color, alpha=0.45) if mask is not None else np.asarray(rgb)
    if prompt is not None:
        img = colors.draw_prompt(img, *prompt)
    return panel_from_overlay(img, color, title=title, detail=detail)


def difference_image(rgb: np.ndarray, a: np.ndarray, b: np.ndarray, color_a, color_b, *, title: str,
                     prompt=None) -> np.ndarray:
    """Where two masks disagree: only A in A's colour, only B in B's colour, both in white; the rest dimmed."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    out = np.asarray(rgb, np.float32) * 0.35
    for sel, c in ((a & ~b, color_a), (b & ~a, color_b), (a & b, (255, 255, 255))):
        out[sel] = 0.25 * out[sel] + 0.75 * np.asarray(c, np.float32)
    union = int((a | b).sum())
    dis = int((a ^ b).sum())
    detail = f"disagree on {dis:,} px ({100.0 * dis / union:.0f}% of the union)" if union else "both masks empty"
    img = _with_prompt(_scale(out.astype(np.uint8)), prompt, _scale(out.astype(np.uint8)).shape[1] // rgb.shape[1])
    band = _band(img.shape[1], int(round(BAND * img.shape[0])), title, detail, color_a)
    return np.concatenate([band, img], axis=0)


@dataclass(frozen=True)
class Panel:
    """One panel to show: its key (model name, `GT` or `DIFF`) and its finished image."""

    key: str
    image: np.ndarray


class CompareView:
    """The viewport panels of one tab (its own scene nodes; nothing here is shared with other tabs)."""

    def __init__(self, client: viser.ClientHandle, *, camera_wxyz: tuple[float, float, float, float],
                 on_camera_back: Callable[[], None] | None = None) -> None:
        self.client = client
        self.camera_wxyz = camera_wxyz
        self.on_camera_back = on_camera_back
        self._handles: dict[str, viser.ImageHandle] = {}
        self._layout: dict[str, tuple[tuple[float, float, float], float, float]] = {}  # key -> centre, w, h
        self._frame_hw: tuple[int, int] | None = None
        self._band_px = 0
        self._panel_hw = (0, 0)
        self._anchor: tuple[float, float, float] | None = None  # (x centre, y bottom, depth) of the grid
        self.shown = False
        self._lock = threading.RLock()  # the tab's segmentation thread and its pool both draw here

    @property
    def keys(self) -> list[str]:
        return list(self._handles)

    def set_anchor(self, x_centre: float, y_top_of_cloud: float, depth: float, width: float) -> None:
        """Where the grid sits (camera frame, metres): centred on x, above the cloud's top, at the cloud's depth;
        `width` is one panel's width (the frame's width at that depth)."""
        self._anchor = (x_centre, y_top_of_cloud, depth, width)

    def show(self, panels: list[Panel], frame_hw: tuple[int, int]) -> None:
        """Show `panels` (in order), replacing what was shown; turns the camera to them when they appear."""
        if not panels or self._anchor is None:
            self.hide()
            return
        with self._lock:  # the tab's segmentation thread and its pool both draw here
            scene = self.client.scene
            keys = [p.key for p in panels]
            ph, pw = panels[0].image.shape[:2]
            relayout = keys != list(self._handles) or (ph, pw) != self._panel_hw or frame_hw != self._frame_hw
            if relayout:
                for h in self._handles.values():
                    h.remove()
                self._handles, self._layout = {}, {}
                self._frame_hw, self._panel_hw = frame_hw, (ph, pw)
                fh, _ = frame_hw
                self._band_px = ph - int(round(fh * pw / frame_hw[1]))
                scene.add_frame("/compare", wxyz=self.camera_wxyz, position=(0.0, 0.0, 0.0), show_axes=False)
                cols, rows = grid_shape(len(panels))
                x0, y_top, z, w = self._anchor
                h = w * ph / pw
                gap = 0.05 * w
                gw, gh = cols * w + (cols - 1) * gap, rows * h + (rows - 1) * gap
                for i, p in enumerate(panels):
                    c, r = i % cols, i // cols
                    cx = x0 - gw / 2 + w / 2 + c * (w + gap)
                    cy = y_top - 0.12 * w - gh + h / 2 + r * (h + gap)
                    self._layout[p.key] = ((cx, cy, z), w, h)
                    self._handles[p.key] = scene.add_image(node_name(p.key), p.image, w, h, wxyz=(1.0, 0.0, 0.0, 0.0),
                                                           position=(cx, cy, z), format="jpeg", jpeg_quality=88)
            else:
                for p in panels:
                    self._handles[p.key].image = p.image
            if not self.shown:
                self.shown = True
                self.look()

    def hide(self) -> None:
        """Remove the panels; the camera turns back to the cloud if they were shown."""
        with self._lock:
            self._hide()

    def _hide(self) -> None:
        for h in self._handles.values():
            h.remove()
        self._handles, self._layout = {}, {}
        self._panel_hw = (0, 0)
        if self.shown:
            self.shown = False
            if self.on_camera_back is not None:
                self.on_camera_back()

    def grid_bounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(min corner, max corner) of the shown panels in the camera frame, or None."""
        if not self._layout:
            return None
        lo = np.array([min(c[0] - w / 2 for c, w, _ in self._layout.values()),
                       min(c[1] - h / 2 for c, _, h in self._layout.values()), 0.0])
        hi = np.array([max(c[0] + w / 2 for c, w, _ in self._layout.values()),
                       max(c[1] + h / 2 for c, _, h in self._layout.values()), 0.0])
        z = next(iter(self._layout.values()))[0][2]
        lo[2] = hi[2] = z
        return lo, hi

    def look(self) -> None:
        """Point this tab's camera straight at the panels, leaving room for the control panel on the right."""
        b = self.grid_bounds()
        if b is None:
            return
        lo, hi = b
        gw, gh = hi[0] - lo[0], hi[1] - lo[1]
        try:
            cam = self.client.camera
            vfov = float(cam.fov) if cam.fov else 0.9
            aspect = float(cam.aspect) if cam.aspect else 1.6
        except Exception:  # noqa: BLE001 - a synthetic client has no camera
            vfov, aspect = 0.9, 1.6
        tan_v = np.tan(vfov / 2)
        tan_h = tan_v * aspect
        usable = 0.70  # of the view's width: the control panel covers the rest
        dist = max(gw * 1.06 / (2 * tan_h * usable), gh * 1.12 / (2 * tan_v))
        view_w = 2 * dist * tan_h
        centre = (lo + hi) / 2
        target = centre + np.array([(1 - usable) / 2 * view_w, 0.0, 0.0])
        eye = target - np.array([0.0, 0.0, dist])
        R = picking.quat_to_matrix(self.camera_wxyz)
        picking.aim_camera(self.client, R, eye, target)

    def pixel_at(self, origin, direction) -> tuple[str, float, float] | None:
        """(panel key, x, y) frame pixel under a world ray when it hits a shown panel's image, else None."""
        if not self._layout or self._frame_hw is None:
            return None
        fh, fw = self._frame_hw
        ph, pw = self._panel_hw
        R = picking.quat_to_matrix(self.camera_wxyz)
        for key, (c, w, h) in self._layout.items():
            hit = picking.ray_plane_hit(origin, direction, picking.matrix_to_quat(R), R @ np.asarray(c))
            if hit is None:
                continue
            px = picking.image_hit_to_pixel(hit, w, h, pw, ph)
            if px is None:
                continue
            x, y = px
            y -= self._band_px
            if y < 0:
                continue  # the label band
            f = pw / fw
            return key, float(min(x / f, fw - 1)), float(min(y / f, fh - 1))
        return None

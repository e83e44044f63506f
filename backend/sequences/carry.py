"""Carrying a mask from one frame to the next, and turning a carried mask into a SAM prompt (numpy + OpenCV).

The carry is dense optical flow (OpenCV's Farnebäck) computed from the next frame back to the previous one, so
every pixel of the next frame looks up where it came from; the previous mask is sampled there. With depth, a
carried pixel whose depth disagrees with the depth it was carried from (both valid) is dropped: flow bleeds
across object edges onto the background, depth does not.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from backend.config_json import JsonConfig, require, require_int, require_number
from backend.models.preprocess import geometry
from backend.models.prompt import Prompt, farthest_interior_point

__all__ = ["FlowConfig", "backward_flow", "carry_mask", "mask_to_logits", "mask_prompt"]


@dataclass(frozen=True)
class FlowConfig(JsonConfig):
    """Farnebäck dense flow settings and the depth gate of a carried mask."""

    pyr_scale: float = 0.5  # image scale between pyramid levels (< 1)
    levels: int = 4  # pyramid levels: more follows larger motions
    winsize: int = 15  # averaging window (pixels): larger is smoother and more robust to noise
    iterations: int = 3  # iterations per pyramid level
    poly_n: int = 5  # pixel neighbourhood of the polynomial expansion (5 or 7)
    poly_sigma: float = 1.1  # Gaussian sigma of that expansion (1.1 for poly_n 5, 1.5 for 7)
    use_depth: bool = True  # drop carried pixels whose depth jumps (both depths valid)
    depth_tol_m: float = 0.04  # allowed depth change of a carried pixel between frames (metres)

    def __post_init__(self) -> None:
        c = "FlowConfig"
        require(isinstance(self.pyr_scale, (int, float)) and 0.0 < self.pyr_scale < 1.0, c, "pyr_scale",
                f"must be in (0, 1), got {self.pyr_scale!r}")
        for name in ("levels", "winsize", "iterations"):
            require_int(getattr(self, name), c, name, lo=1, hi=1000)
        require(self.poly_n in (5, 7), c, "poly_n", f"must be 5 or 7, got {self.poly_n!r}")
        require_number(self.poly_sigma, c, "poly_sigma", lo=1e-6, hi=100.0)
        require(isinstance(self.use_depth, bool), c, "use_depth", f"must be true or false, got {self.use_depth!r}")
        require_number(self.depth_tol_m, c, "depth_tol_m", lo=1e-9, hi=100.0)


def _gray(rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(np.ascontiguousarray(rgb, np.uint8), cv2.COLOR_RGB2GRAY)


def backward_flow(prev_rgb: np.ndarray, next_rgb: np.ndarray, config: FlowConfig = FlowConfig()) -> np.ndarray:
    """Dense flow from `next_rgb` back to `prev_rgb`: next(y, x) shows what prev showed at (x + fx, y + fy).

    Args:
        prev_rgb, next_rgb: uint8[H, W, 3] RGB of two frames of the same size.
    Returns:
        float32[H, W, 2] (fx, fy) in pixels.
    """
    if prev_rgb.shape != next_rgb.shape:
        raise ValueError(f"backward_flow: frames differ in size {prev_rgb.shape} vs {next_rgb.shape}")
    c = config
    return cv2.calcOpticalFlowFarneback(_gray(next_rgb), _gray(prev_rgb), None, c.pyr_scale, int(c.levels),
                                        int(c.winsize), int(c.iterations), int(c.poly_n), c.poly_sigma, 0)


def carry_mask(mask: np.ndarray, flow: np.ndarray, *, prev_depth: np.ndarray | None = None,
               next_depth: np.ndarray | None = None, config: FlowConfig = FlowConfig()) -> np.ndarray:
    """The previous frame's bool[H, W] mask carried into the next frame along `backward_flow`.

    Args:
        mask: bool[H, W] in the previous frame.
        flow: float32[H, W, 2] from `backward_flow(prev, next)`.
        prev_depth, next_depth: float32[H, W] metres (0 = missing); with both and `config.use_depth`, carried
            pixels whose depth changed by more than `config.depth_tol_m` are dropped.
    Returns:
        bool[H, W] in the next frame.
    """
    h, w = mask.shape
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    mx, my = gx + flow[..., 0], gy + flow[..., 1]
    carried = cv2.remap(mask.astype(np.float32), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                        borderValue=0) > 0.5
    if config.use_depth and prev_depth is not None and next_depth is not None:
        src = cv2.remap(prev_depth.astype(np.float32), mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                        borderValue=0)
        jump = (src > 0) & (next_depth > 0) & (np.abs(src - next_depth) > config.depth_tol_m)
        gated = carried & ~jump
        if gated.sum() >= 0.5 * carried.sum():  # a gate that would erase most of it is the depth's fault
            carried = gated
    return carried


def mask_to_logits(mask: np.ndarray, *, image_size: int, low_res_size: int, scale: float = 8.0,
                   square: bool = False) -> np.ndarray:
    """A full-resolution bool[H, W] mask as SAM's `mask_input`: float32[s, s] logits (+scale inside, -scale out)
    in the model's low-res padded frame (resize longest side to `image_size`, pad bottom/right, downsample to
    `low_res_size`; `square`: SAM 2's square resize, no padding)."""
    geo = geometry(mask.shape, image_size, square=square)
    rh, rw = geo.resized_hw
    m = cv2.resize(mask.astype(np.float32), (rw, rh), interpolation=cv2.INTER_AREA)
    pad = np.zeros((image_size, image_size), np.float32)
    pad[:rh, :rw] = m
    low = cv2.resize(pad, (low_res_size, low_res_size), interpolation=cv2.INTER_AREA)
    return ((2.0 * low - 1.0) * scale).astype(np.float32)


def interior_points(mask: np.ndarray, n: int) -> np.ndarray:
    """Up to `n` points (x, y) deep inside a bool[H, W] mask, spread apart: the farthest interior point first,
    then each next one the deepest pixel outside the discs (radius = its depth) around those chosen."""
    m = np.asarray(mask, bool)
    pts = [farthest_interior_point(m)]
    dt = ndimage.distance_transform_edt(np.pad(m, 1))[1:-1, 1:-1]
    free = dt.copy()
    yy, xx = np.mgrid[0:m.shape[0], 0:m.shape[1]]
    for _ in range(n - 1):
        x, y = pts[-1]
        r = max(dt[int(y), int(x)], 1.0)
        free[(xx - x) ** 2 + (yy - y) ** 2 <= r * r] = 0
        if free.max() < max(2.0, 0.35 * dt.max()):
            break
        y2, x2 = np.unravel_index(int(np.argmax(free)), free.shape)
        pts.append(np.array([x2, y2], np.float64))
    return np.stack(pts)


def mask_prompt(mask: np.ndarray, *, n_points: int, image_size: int, low_res_size: int,
                use_box: bool = True, use_mask: bool = True, square: bool = False) -> Prompt:
    """The prompt for the next frame from a carried bool[H, W] mask: its tight box (XYXY pixels), `n_points`
    positive interior points and the mask as low-res logits (`mask_to_logits`). The mask must not be empty."""
    ys, xs = np.nonzero(mask)
    pts = interior_points(mask, n_points)
    box = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], np.float64) if use_box else None
    p = Prompt(points=pts, labels=np.ones(len(pts), np.int64), box=box)
    if use_mask:
        p = p.with_mask(mask_to_logits(mask, image_size=image_size, low_res_size=low_res_size, square=square))
    return p

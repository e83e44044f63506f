"""Register a depth image to the colour camera, as librealsense's `rs2::align` does: pure array maths.

Each depth pixel's footprint (its corners at +-0.5 px) is deprojected with the depth intrinsics, moved into the
colour camera by the extrinsic, projected with the colour intrinsics, and the colour pixels whose centres it
covers (at least the one under its centre) get the point's depth along the colour camera's axis.
(librealsense rounds the corners outwards, which paints 2x2 pixels per depth pixel even under an identity
mapping; covering centres keeps an identity mapping exact.) Where several depth pixels land on one colour pixel
the nearest wins; colour pixels nothing lands on are holes (0 = missing). Distortion is not modelled (rectified
streams).
"""

from __future__ import annotations

import numpy as np

from backend.data.frame import CameraIntrinsics

__all__ = ["register_depth"]


def register_depth(depth: np.ndarray, depth_k: CameraIntrinsics, colour_k: CameraIntrinsics,
                   T_colour_depth: np.ndarray, *, max_footprint: int = 8) -> np.ndarray:
    """Depth re-rendered in the colour camera.

    Args:
        depth: float32[Hd, Wd] metres along the depth camera's axis, 0 = missing.
        depth_k, colour_k: intrinsics (pixels) of the depth and colour images.
        T_colour_depth: 4x4 transform taking depth-camera points (metres, OpenCV axes) to colour-camera points.
        max_footprint: largest footprint in colour pixels per axis (longer ones, at grazing edges, are clipped).

    Returns:
        float32[Hc, Wc] metres along the colour camera's axis, 0 = missing.
    """
    depth = np.asarray(depth, np.float32)
    if depth.shape != (depth_k.height, depth_k.width):
        raise ValueError(f"depth is {depth.shape[1]}x{depth.shape[0]} but depth_k is {depth_k.width}x{depth_k.height}")
    T = np.asarray(T_colour_depth, np.float64).reshape(4, 4)
    H, W = colour_k.height, colour_k.width
    v, u = np.nonzero(depth > 0)
    z = depth[v, u]
    x = z * ((np.arange(depth_k.width, dtype=np.float32) - np.float32(depth_k.cx)) / np.float32(depth_k.fx))[u]
    y = z * ((np.arange(depth_k.height, dtype=np.float32) - np.float32(depth_k.cy)) / np.float32(depth_k.fy))[v]
    R, t = T[:3, :3].astype(np.float32), T[:3, 3].astype(np.float32)
    p = [R[i, 0] * x + R[i, 1] * y + R[i, 2] * z + t[i] for i in range(3)]  # pixel centres in the colour camera
    # the footprint's corners (+-0.5 px in the depth image) sit at p -+ z * half, half = R (0.5/fx, 0.5/fy, 0)
    half = (R[:, 0] * np.float32(0.5 / depth_k.fx) + R[:, 1] * np.float32(0.5 / depth_k.fy)).astype(np.float32)
    fx, fy, cx, cy = (np.float32(a) for a in (colour_k.fx, colour_k.fy, colour_k.cx, colour_k.cy))

    def project(sign: float) -> tuple[np.ndarray, np.ndarray]:
        q = [p[i] + np.float32(sign) * half[i] * z for i in range(3)]
        with np.errstate(divide="ignore", invalid="ignore"):
            return q[0] / q[2] * fx + cx, q[1] / q[2] * fy + cy

    zc = p[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xc, yc = p[0] / zc * fx + cx, p[1] / zc * fy + cy
    x0, y0 = project(-1.0)
    x1, y1 = project(1.0)
    # colour pixels whose centres lie in the footprint [a, b); at least the one under the footprint's centre
    xa, xb = np.ceil(np.minimum(x0, x1)), np.ceil(np.maximum(x0, x1)) - 1
    ya, yb = np.ceil(np.minimum(y0, y1)), np.ceil(np.maximum(y0, y1)) - 1
    thin_x, thin_y = xb < xa, yb < ya
    xa[thin_x] = xb[thin_x] = np.floor(xc[thin_x] + 0.5)
    ya[thin_y] = yb[thin_y] = np.floor(yc[thin_y] + 0.5)
    keep = (zc > 0) & np.isfinite(xa) & np.isfinite(ya) & (xb >= 0) & (xa < W) & (yb >= 0) & (ya < H)
    xa, xb, ya, yb, zc = (a[keep] for a in (xa, xb, ya, yb, zc))
    xa, ya = np.maximum(xa, 0).astype(np.int64), np.maximum(ya, 0).astype(np.int64)
    xb = np.minimum(np.minimum(xb, W - 1).astype(np.int64), xa + max_footprint - 1)
    yb = np.minimum(np.minimum(yb, H - 1).astype(np.int64), ya + max_footprint - 1)
    out = np.full(H * W, np.inf, np.float32)
    span_x = int((xb - xa).max(initial=0))
    span_y = int((yb - ya).max(initial=0))
    base = ya * W + xa
    for dy in range(span_y + 1):
        for dx in range(span_x + 1):
            if dx == 0 and dy == 0:
                np.minimum.at(out, base, zc)
                continue
            sel = (xa + dx <= xb) & (ya + dy <= yb)
            np.minimum.at(out, base[sel] + (dy * W + dx), zc[sel])
    out[np.isinf(out)] = 0.0
    return out.reshape(H, W)

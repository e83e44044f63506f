"""Point clouds from RGB-D frames, and fitting pinhole intrinsics to an organized point cloud (pure maths)."""

from __future__ import annotations

import numpy as np

from backend.data.frame import CameraIntrinsics, RGBDFrame

__all__ = ["point_cloud", "backproject", "fit_intrinsics"]


def backproject(
    depth: np.ndarray, intrinsics: CameraIntrinsics, *, stride: int = 1, max_points: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Back-project every valid depth pixel to a 3-D point in the camera frame.

    Args:
        depth: float[H, W] planar depth in metres, 0 / NaN / Inf = missing.
        intrinsics: pinhole camera of the image (pixel (0, 0) is the centre of the top-left pixel).
        stride: keep every `stride`-th row and column (>= 1).
        max_points: keep at most this many points, chosen evenly (deterministically) along the valid pixels.
    Returns:
        points float32[N, 3] metres, OpenCV camera frame (+x right, +y down, +z forward);
        pixels int32[N, 2] the (x, y) pixel each point came from, in row-major order.
    """
    if int(stride) != stride or stride < 1:
        raise ValueError(f"stride must be a positive integer, got {stride!r}")
    if max_points is not None and (int(max_points) != max_points or max_points < 0):
        raise ValueError(f"max_points must be a non-negative integer or None, got {max_points!r}")
    depth = np.asarray(depth)
    if depth.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(
            f"depth is {depth.shape[1]}x{depth.shape[0]} but intrinsics are for "
            f"{intrinsics.width}x{intrinsics.height}"
        )
    sub = depth[::stride, ::stride]
    valid = (sub > 0) & (sub < np.inf)  # NaN compares False
    rows, cols = np.nonzero(valid)
    if max_points is not None and rows.size > max_points:
        keep = (np.arange(max_points, dtype=np.int64) * rows.size) // max(max_points, 1)
        rows, cols = rows[keep], cols[keep]
    z = sub[rows, cols].astype(np.float32, copy=False)
    # per-column / per-row ray slopes, computed once: x = (u - cx) / fx * z, y = (v - cy) / fy * z
    u_all = np.arange(0, depth.shape[1], stride, dtype=np.float32)
    v_all = np.arange(0, depth.shape[0], stride, dtype=np.float32)
    rx = (u_all - np.float32(intrinsics.cx)) / np.float32(intrinsics.fx)
    ry = (v_all - np.float32(intrinsics.cy)) / np.float32(intrinsics.fy)
    points = np.empty((z.size, 3), np.float32)
    np.multiply(rx[cols], z, out=points[:, 0])
    np.multiply(ry[rows], z, out=points[:, 1])
    points[:, 2] = z
    pixels = np.empty((z.size, 2), np.int32)
    pixels[:, 0] = cols * stride
    pixels[:, 1] = rows * stride
    return points, pixels


def point_cloud(
    frame: RGBDFrame, *, stride: int = 1, max_points: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The frame's valid depth pixels as a coloured point cloud in the camera frame.

    Args:
        frame: an `RGBDFrame` (depth float32 metres, 0 = missing).
        stride: keep every `stride`-th row and column (>= 1).
        max_points: keep at most this many points, subsampled evenly and deterministically.
    Returns:
        points float32[N, 3] metres, OpenCV camera frame (+x right, +y down, +z forward);
        colors uint8[N, 3] RGB of each point's pixel;
        pixels int32[N, 2] (x, y) pixel of each point, so a picked point maps back to the image.
    """
    points, pixels = backproject(frame.depth, frame.intrinsics, stride=stride, max_points=max_points)
    colors = frame.rgb[pixels[:, 1], pixels[:, 0]]
    return points, np.ascontiguousarray(colors, dtype=np.uint8), pixels


def fit_intrinsics(xyz: np.ndarray, width: int, height: int, *, min_points: int = 3) -> tuple[CameraIntrinsics, float]:
    """Fit fx, fy, cx, cy by least squares to an organized point cloud (one point per pixel, row-major).

    Solves u = fx·X/Z + cx and v = fy·Y/Z + cy over the points with finite, positive Z.

    Args:
        xyz: float[width*height, 3] (or [height, width, 3]) points in the camera frame; NaN = no point.
        width, height: image size in pixels.
    Returns:
        (intrinsics, rms reprojection residual in pixels).
    Raises:
        ValueError: fewer than `min_points` valid points, or the points don't constrain the fit.
    """
    pts = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    if pts.shape[0] != width * height:
        raise ValueError(f"organized cloud has {pts.shape[0]} points, expected width*height = {width * height}")
    v, u = np.divmod(np.arange(pts.shape[0]), width)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(pts).all(axis=1) & (pts[:, 2] > 0)
    if ok.sum() < min_points:
        raise ValueError(f"only {int(ok.sum())} valid points in the cloud, need at least {min_points} to fit intrinsics")
    a = pts[ok, 0] / pts[ok, 2]
    b = pts[ok, 1] / pts[ok, 2]
    if np.ptp(a) < 1e-9 or np.ptp(b) < 1e-9:
        raise ValueError("the cloud's points span a single image column or row: intrinsics are not determined")
    sol_x, *_ = np.linalg.lstsq(np.stack([a, np.ones_like(a)], axis=1), u[ok].astype(np.float64), rcond=None)
    sol_y, *_ = np.linalg.lstsq(np.stack([b, np.ones_like(b)], axis=1), v[ok].astype(np.float64), rcond=None)
    res = np.concatenate([sol_x[0] * a + sol_x[1] - u[ok], sol_y[0] * b + sol_y[1] - v[ok]])
    K = CameraIntrinsics(float(sol_x[0]), float(sol_y[0]), float(sol_x[1]), float(sol_y[1]), int(width), int(height))
    return K, float(np.sqrt(np.mean(res**2)))

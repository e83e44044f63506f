"""Pure maths of picking: a click ray or a screen rectangle -> RGB-D pixels (no viser, no IO).

Conventions: the point cloud lives in a scene frame `/rgbd_cam` whose pose in the world is T_world_cam
(rotation R as wxyz quaternion, translation t); points are in the OpenCV camera frame (+x right, +y down, +z
forward, metres); pixels are (x, y) with (0, 0) the centre of the top-left pixel. Screen positions are viser's:
(x, y) in [0, 1], (0, 0) the top-left corner of the canvas.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import viser

__all__ = [
    "quat_to_matrix",
    "matrix_to_quat",
    "ray_to_local",
    "pick_point",
    "pixel_of_point",
    "ray_plane_hit",
    "image_hit_to_pixel",
    "project_to_screen",
    "rect_to_pixels",
    "mask_bbox",
]


def quat_to_matrix(wxyz) -> np.ndarray:
    """float64[3, 3] rotation matrix of a (w, x, y, z) quaternion (normalised first)."""
    w, x, y, z = np.asarray(wxyz, dtype=np.float64) / np.linalg.norm(wxyz)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat(R) -> np.ndarray:
    """(w, x, y, z) float64[4] of a 3x3 rotation matrix (w >= 0)."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = [0.0, 0.0, 0.0, 0.0]
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q = np.asarray(q)
    return q if q[0] >= 0 else -q


def ray_to_local(origin, direction, wxyz, position) -> tuple[np.ndarray, np.ndarray]:
    """A world ray expressed in a frame with pose (wxyz, position): o = Rᵀ(o_w − t), d = Rᵀd_w (unit)."""
    R = quat_to_matrix(wxyz)
    o = R.T @ (np.asarray(origin, np.float64) - np.asarray(position, np.float64))
    d = R.T @ np.asarray(direction, np.float64)
    return o, d / np.linalg.norm(d)


def pick_point(points: np.ndarray, origin, direction, *, max_angle: float = 0.01) -> int | None:
    """Index of the front-most point within `max_angle` radians of the ray, or None.

    Args:
        points: float[N, 3] in the same frame as the ray.
        origin, direction: the ray (direction need not be unit).
        max_angle: angular tolerance in radians; when no point is that close, the closest point within
            4 x max_angle is taken (so clicks between sparse points still land), else None.
    """
    if len(points) == 0:
        return None
    o = np.asarray(origin, np.float64)
    d = np.asarray(direction, np.float64)
    d = d / np.linalg.norm(d)
    v = np.asarray(points, np.float64) - o
    dist = np.linalg.norm(v, axis=1)
    along = v @ d
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.where(dist > 0, along / dist, -1.0)
    cos_min = np.cos(max_angle)
    hit = np.flatnonzero((cos >= cos_min) & (along > 0))
    if hit.size:
        return int(hit[np.argmin(along[hit])])
    best = int(np.argmax(cos))
    if along[best] > 0 and cos[best] >= np.cos(4 * max_angle):
        return best
    return None


def pixel_of_point(pixels: np.ndarray, index: int) -> tuple[int, int]:
    """(x, y) pixel of point `index` from `point_cloud`'s int32[N, 2] pixel table."""
    x, y = pixels[index]
    return int(x), int(y)


def ray_plane_hit(origin, direction, wxyz, position) -> tuple[float, float] | None:
    """Where a world ray meets the local z = 0 plane of a frame (an image node): local (x, y), or None."""
    o, d = ray_to_local(origin, direction, wxyz, position)
    if abs(d[2]) < 1e-12:
        return None
    s = -o[2] / d[2]
    if s <= 0:
        return None
    p = o + s * d
    return float(p[0]), float(p[1])


def image_hit_to_pixel(local_xy, render_width: float, render_height: float, width: int, height: int
                       ) -> tuple[float, float] | None:
    """Map a hit on a viser scene image (local frame: centred, x right, y down the image) to a pixel (x, y).

    Returns None when the hit is off the image.

    Args:
        local_xy: hit in the image node's own frame (metres of the scene).
        render_width, render_height: the node's size in the scene.
        width, height: the image size in pixels.
    """
    lx, ly = local_xy
    fu = lx / render_width + 0.5
    fv = 0.5 + ly / render_height
    if not (0.0 <= fu <= 1.0 and 0.0 <= fv <= 1.0):
        return None
    x = min(max(fu * width - 0.5, 0.0), width - 1.0)
    y = min(max(fv * height - 0.5, 0.0), height - 1.0)
    return x, y


def project_to_screen(points_world: np.ndarray, cam_wxyz, cam_position, fov: float, aspect: float
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Project world points through a viser client camera.

    Args:
        points_world: float[N, 3].
        cam_wxyz, cam_position: R_world_cam / t of the viewer camera (OpenCV convention: +z forward, -y up).
        fov: vertical field of view in radians; aspect: width / height.
    Returns:
        screen float64[N, 2] (x, y) in [0, 1] when visible (top-left origin); in_front bool[N].
    """
    R = quat_to_matrix(cam_wxyz)
    pc = (np.asarray(points_world, np.float64) - np.asarray(cam_position, np.float64)) @ R
    z = pc[:, 2]
    in_front = z > 1e-6
    f = 0.5 / np.tan(fov / 2.0)  # focal length in units of the screen height
    with np.errstate(divide="ignore", invalid="ignore"):
        sx = 0.5 + f * pc[:, 0] / z / aspect
        sy = 0.5 + f * pc[:, 1] / z
    return np.stack([sx, sy], axis=1), in_front


def rect_to_pixels(points_world: np.ndarray, pixels: np.ndarray, screen_min, screen_max, *, cam_wxyz, cam_position,
                   fov: float, aspect: float, width: int, height: int) -> np.ndarray:
    """bool[H, W] mask of the image pixels whose points fall inside a screen rectangle.

    Args:
        points_world: float[N, 3] cloud in world coordinates; pixels: int[N, 2] (x, y) of each point.
        screen_min, screen_max: rectangle corners, viser screen coordinates (any order).
    """
    screen, front = project_to_screen(points_world, cam_wxyz, cam_position, fov, aspect)
    lo = np.minimum(screen_min, screen_max)
    hi = np.maximum(screen_min, screen_max)
    inside = front & np.all((screen >= lo) & (screen <= hi), axis=1)
    mask = np.zeros((height, width), bool)
    sel = pixels[inside]
    mask[sel[:, 1], sel[:, 0]] = True
    return mask


def mask_bbox(mask: np.ndarray) -> tuple[float, float, float, float] | None:
    """Tight XYXY box (pixel edges: x2 = last column + 1) around a bool mask, or None when it is empty."""
    ys, xs = np.nonzero(mask)
    if xs.size == 0:
        return None
    return float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)


def aim_camera(client: viser.ClientHandle, rotation: np.ndarray, eye: np.ndarray, target: np.ndarray) -> None:
    """Point a client's camera from `eye` at `target` (both in the un-rotated frame, turned by `rotation` [3, 3]),
    with image-up as up. A synthetic test client without a live camera is left alone."""
    try:
        client.camera.position = tuple(rotation @ eye)
        client.camera.look_at = tuple(rotation @ target)
        client.camera.up_direction = tuple(rotation @ np.array([0.0, -1.0, 0.0]))
    except Exception:  # noqa: BLE001 - a synthetic test client has no live camera
        pass

"""The trial's camera and the geometry between its pixels and the world (pure maths).

The camera is the scenario's own sensor (intrinsics, noise model) posed as the domain poses its cameras, drawn
from the trial's random generator: every model of a trial sees through the same camera.
"""

from __future__ import annotations

import numpy as np

from backend.data.frame import RGBDFrame
from backend.data.synthetic.builder import camera_path
from backend.data.synthetic.domains import DomainConfig
from backend.data.synthetic.scene import Scene
from backend.data.synthetic.sensor import Camera

__all__ = ["trial_camera", "backproject", "world_points"]


def trial_camera(domain: DomainConfig, scene: Scene, rng: np.random.Generator, *, width: int, height: int) -> Camera:
    """One camera viewing `scene` the way `domain` poses cameras (distance, elevation, roll), at width x height."""
    return camera_path(domain, scene, rng, 1, width=width, height=height)[0]


def backproject(depth: np.ndarray, K: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points of the pixels with depth (inside `mask` when given).

    Args:
        depth: float32[H, W] planar depth in metres, 0 = missing.
        K: float[3, 3] pinhole matrix (pixels).
        mask: bool[H, W] or None.

    Returns:
        (points float64[N, 3] in the OpenCV camera frame (m), pixel indices int64[N] into the flattened image).
    """
    valid = depth > 0
    if mask is not None:
        valid &= mask.astype(bool)
    idx = np.flatnonzero(valid)
    h, w = depth.shape
    v, u = np.divmod(idx, w)
    z = depth.reshape(-1)[idx].astype(np.float64)
    x = (u - K[0, 2]) / K[0, 0] * z
    y = (v - K[1, 2]) / K[1, 1] * z
    return np.stack([x, y, z], axis=1), idx


def world_points(frame: RGBDFrame, camera_pose: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """World points float64[N, 3] (m) and flat pixel indices int64[N] of a frame's valid depth pixels (inside
    `mask` when given), using the 4x4 camera-to-world `camera_pose`."""
    pts, idx = backproject(frame.depth, frame.intrinsics.K, mask)
    return pts @ camera_pose[:3, :3].T + camera_pose[:3, 3], idx

"""Core RGB-D types shared by every dataset loader, the synthetic renderer, the models and the studio."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from backend.errors import DatasetError

__all__ = ["CameraIntrinsics", "RGBDFrame"]


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of a camera, in pixels.

    Args:
        fx, fy: focal lengths in pixels.
        cx, cy: principal point in pixels, (x, y) with (0, 0) the centre of the top-left pixel.
        width, height: image size in pixels.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in ("fx", "fy"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"CameraIntrinsics.{name} must be a positive focal length in pixels, got {v!r}")
        for name in ("cx", "cy"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"CameraIntrinsics.{name} must be finite, got {getattr(self, name)!r}")
        for name in ("width", "height"):
            v = getattr(self, name)
            if int(v) != v or v <= 0:
                raise ValueError(f"CameraIntrinsics.{name} must be a positive integer, got {v!r}")

    @property
    def K(self) -> np.ndarray:
        """The 3x3 camera matrix, float64."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_matrix(cls, K: Any, width: int, height: int) -> "CameraIntrinsics":
        """Build from a 3x3 camera matrix (any array-like, row-major)."""
        K = np.asarray(K, dtype=np.float64).reshape(3, 3)
        return cls(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(width), int(height))

    def scaled(self, width: int, height: int) -> "CameraIntrinsics":
        """The same camera resampled to another image size."""
        sx, sy = width / self.width, height / self.height
        return CameraIntrinsics(
            self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5, int(width), int(height)
        )

    def to_dict(self) -> dict[str, float]:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "width": self.width, "height": self.height}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "CameraIntrinsics":
        return cls(float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]), int(d["width"]), int(d["height"]))


@dataclass(frozen=True)
class RGBDFrame:
    """One RGB-D frame in the project's single representation, whatever dataset it came from.

    Args:
        rgb: uint8[H, W, 3], RGB order.
        depth: float32[H, W], metres along the camera's optical axis (planar z); 0 = missing. NaN/Inf are
            replaced by 0 on construction.
        intrinsics: the camera of this frame (width/height equal W/H).
        instances: int32[H, W], 0 = background / table / floor / unlabelled, 1..N = object instances.
        semantic: int32[H, W] class ids (0 = background) or None when the dataset has no classes.
        meta: free-form per-frame metadata (dataset name, source files, ground-truth opaque depth, ...).
    """

    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: CameraIntrinsics
    instances: np.ndarray
    semantic: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        rgb = np.asarray(self.rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise DatasetError(f"RGBDFrame.rgb must be HxWx3, got shape {rgb.shape}")
        if rgb.dtype != np.uint8:
            raise DatasetError(f"RGBDFrame.rgb must be uint8, got {rgb.dtype}")
        h, w = rgb.shape[:2]
        depth = np.asarray(self.depth)
        if depth.shape != (h, w):
            raise DatasetError(f"RGBDFrame.depth has shape {depth.shape} but rgb is {(h, w)}: sizes must match")
        depth = depth.astype(np.float32, copy=True)
        depth[~np.isfinite(depth)] = 0.0
        depth[depth < 0] = 0.0
        instances = np.asarray(self.instances)
        if instances.shape != (h, w):
            raise DatasetError(f"RGBDFrame.instances has shape {instances.shape} but rgb is {(h, w)}")
        instances = instances.astype(np.int32, copy=False)
        semantic = self.semantic
        if semantic is not None:
            semantic = np.asarray(semantic)
            if semantic.shape != (h, w):
                raise DatasetError(f"RGBDFrame.semantic has shape {semantic.shape} but rgb is {(h, w)}")
            semantic = semantic.astype(np.int32, copy=False)
        if (self.intrinsics.width, self.intrinsics.height) != (w, h):
            raise DatasetError(
                f"RGBDFrame intrinsics are for {self.intrinsics.width}x{self.intrinsics.height} "
                f"but the image is {w}x{h}: rescale them with CameraIntrinsics.scaled()"
            )
        object.__setattr__(self, "rgb", rgb)
        object.__setattr__(self, "depth", depth)
        object.__setattr__(self, "instances", instances)
        object.__setattr__(self, "semantic", semantic)

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])

    @property
    def instance_ids(self) -> np.ndarray:
        """Sorted object instance ids present in the frame (background 0 excluded), int32[N]."""
        ids = np.unique(self.instances)
        return ids[ids > 0].astype(np.int32)

    def content_hash(self) -> str:
        """A stable hash of the RGB and depth content (used as the embedding-cache key); computed once."""
        cached = self.__dict__.get("_content_hash")
        if cached is not None:
            return cached
        h = hashlib.blake2b(digest_size=16)
        h.update(np.ascontiguousarray(self.rgb).tobytes())
        h.update(np.ascontiguousarray(self.depth).tobytes())
        h.update(repr(self.rgb.shape).encode())
        digest = h.hexdigest()
        object.__setattr__(self, "_content_hash", digest)  # arrays are not mutated after construction
        return digest

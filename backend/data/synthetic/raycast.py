"""Thin numpy wrapper around open3d's `RaycastingScene` (Embree BVH on the CPU)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import open3d as o3d

__all__ = ["RayHits", "Raycaster", "INVALID_ID", "make_rays"]

INVALID_ID = int(np.iinfo(np.uint32).max)
"""open3d's `RaycastingScene.INVALID_ID` (a miss; the largest uint32): open3d itself (~2 s to import) is imported
by the first `Raycaster`, not by whoever imports the synthetic package."""


def _o3d():
    import open3d

    return open3d


@dataclass(frozen=True)
class RayHits:
    """First hits of N rays: t (float32[N], inf = miss, in units of the ray direction's length),
    geometry index (int64[N], -1 = miss, index into the meshes given to `Raycaster`), triangle index
    (int64[N]) and barycentric (u, v) (float32[N, 2]: point = (1-u-v) v0 + u v1 + v v2)."""

    t: np.ndarray
    geometry: np.ndarray
    triangle: np.ndarray
    uv: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        return self.geometry >= 0


_ROW = np.dtype((np.void, 12))  # one float32[3] row as a single item


def make_rays(origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """float32[N, 6] rays [ox, oy, oz, dx, dy, dz] as open3d wants them.

    origins: float[N, 3] or [3]; dirs: float[N, 3]."""
    rays = np.empty((len(dirs), 6), np.float32)
    o, d = np.asarray(origins), np.asarray(dirs)
    if o.shape == d.shape and _rows_ok(o) and _rows_ok(d):  # whole-row copies: ~2x faster than the strided ones
        pair = rays.view(_ROW)
        pair[:, 0] = o.view(_ROW)[:, 0]
        pair[:, 1] = d.view(_ROW)[:, 0]
        return rays
    rays[:, :3] = o
    rays[:, 3:] = d
    return rays


def _rows_ok(a: np.ndarray) -> bool:
    return a.dtype == np.float32 and a.ndim == 2 and a.shape[1] == 3 and a.flags.c_contiguous


class Raycaster:
    """Casts rays against a fixed list of world-space meshes; geometry ids are the list indices.

    A mesh is a `trimesh.Trimesh` or a (vertices float[V, 3], faces int[F, 3]) pair."""

    def __init__(self, meshes: list) -> None:
        o3d = _o3d()
        self._scene = o3d.t.geometry.RaycastingScene()
        self._ids: list[int] = []
        for mesh in meshes:
            verts, faces = (mesh.vertices, mesh.faces) if hasattr(mesh, "faces") else mesh
            gid = self._scene.add_triangles(
                o3d.core.Tensor(np.ascontiguousarray(verts, np.float32)),
                o3d.core.Tensor(np.ascontiguousarray(faces, np.uint32)),
            )
            self._ids.append(int(gid))
        lut_size = (max(self._ids) + 1) if self._ids else 0
        self._lut = np.full(lut_size + 1, -1, np.int64)  # last entry: misses (INVALID_ID is mapped there)
        self._lut[self._ids] = np.arange(len(self._ids))
        self._identity = self._ids == list(range(len(self._ids)))
        self.n_meshes = len(meshes)

    def _geometry(self, gid: np.ndarray) -> np.ndarray:
        """open3d geometry ids (uint32, INVALID_ID = miss) -> list indices (-1 = miss), int64."""
        if self._identity:
            g = gid.astype(np.int64)
            g[gid == INVALID_ID] = -1
            return g
        return self._lut[np.minimum(gid, len(self._lut) - 1)]

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> RayHits:
        """First hit along each ray. origins: float[N, 3] or [3]; dirs: float[N, 3] (need not be unit)."""
        if self.n_meshes == 0 or len(dirs) == 0:
            return self.cast_rays(np.zeros((len(dirs), 6), np.float32))
        return self.cast_rays(make_rays(origins, dirs))

    def cast_rays(self, rays: np.ndarray) -> RayHits:
        """`cast` of rays already packed as float32[N, 6] (`make_rays`)."""
        n = len(rays)
        if self.n_meshes == 0 or n == 0:
            return RayHits(np.full(n, np.inf, np.float32), np.full(n, -1, np.int64), np.zeros(n, np.int64),
                           np.zeros((n, 2), np.float32))
        r = self._scene.cast_rays(_tensor(rays))
        return RayHits(r["t_hit"].numpy(), self._geometry(r["geometry_ids"].numpy()),
                       r["primitive_ids"].numpy().astype(np.int64), r["primitive_uvs"].numpy())

    def occluded(self, origins: np.ndarray, dirs: np.ndarray, *, tfar: float = 1.0) -> np.ndarray:
        """bool[N]: whether anything lies along origin + t * dir for t in (0, tfar)."""
        if self.n_meshes == 0 or len(dirs) == 0:
            return np.zeros(len(dirs), bool)
        return self.occluded_rays(make_rays(origins, dirs), tfar=tfar)

    def occluded_rays(self, rays: np.ndarray, *, tfar: float = 1.0) -> np.ndarray:
        """`occluded` of rays already packed as float32[N, 6] (`make_rays`)."""
        if self.n_meshes == 0 or len(rays) == 0:
            return np.zeros(len(rays), bool)
        return self._scene.test_occlusions(_tensor(rays), tnear=0.0, tfar=tfar).numpy()


def _tensor(rays: np.ndarray) -> o3d.core.Tensor:
    """Zero-copy open3d view of float32[N, 6] rays (the array must stay alive through the call)."""
    if rays.dtype != np.float32 or rays.ndim != 2 or rays.shape[1] != 6 or not rays.flags.c_contiguous:
        raise ValueError(f"rays must be a C-contiguous float32[N, 6] array (make_rays), got {rays.dtype} {rays.shape}")
    return _o3d().core.Tensor.from_numpy(rays)

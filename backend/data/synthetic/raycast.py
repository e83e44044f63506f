"""Thin numpy wrapper around open3d's `RaycastingScene` (Embree BVH on the CPU)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
import trimesh

__all__ = ["RayHits", "Raycaster", "INVALID_ID"]

INVALID_ID = int(o3d.t.geometry.RaycastingScene.INVALID_ID)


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


class Raycaster:
    """Casts rays against a fixed list of world-space meshes; geometry ids are the list indices.

    A mesh is a `trimesh.Trimesh` or a (vertices float[V, 3], faces int[F, 3]) pair."""

    def __init__(self, meshes: list) -> None:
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

    @staticmethod
    def _rays(origins: np.ndarray, dirs: np.ndarray) -> o3d.core.Tensor:
        rays = np.empty((len(dirs), 6), np.float32)
        rays[:, :3] = origins
        rays[:, 3:] = dirs
        return o3d.core.Tensor.from_numpy(rays)  # zero copy (rays stays alive through the call)

    def _geometry(self, gid: np.ndarray) -> np.ndarray:
        """open3d geometry ids (uint32, INVALID_ID = miss) -> list indices (-1 = miss), int64."""
        if self._identity:
            g = gid.astype(np.int64)
            g[gid == INVALID_ID] = -1
            return g
        return self._lut[np.minimum(gid, len(self._lut) - 1)]

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> RayHits:
        """First hit along each ray. origins: float[N, 3] or [3]; dirs: float[N, 3] (need not be unit)."""
        n = len(dirs)
        if self.n_meshes == 0 or n == 0:
            return RayHits(np.full(n, np.inf, np.float32), np.full(n, -1, np.int64), np.zeros(n, np.int64),
                           np.zeros((n, 2), np.float32))
        rays = self._rays(origins, dirs)
        r = self._scene.cast_rays(rays)
        return RayHits(r["t_hit"].numpy(), self._geometry(r["geometry_ids"].numpy()),
                       r["primitive_ids"].numpy().astype(np.int64), r["primitive_uvs"].numpy())

    def occluded(self, origins: np.ndarray, dirs: np.ndarray, *, tfar: float = 1.0) -> np.ndarray:
        """bool[N]: whether anything lies along origin + t * dir for t in (0, tfar)."""
        if self.n_meshes == 0 or len(dirs) == 0:
            return np.zeros(len(dirs), bool)
        rays = self._rays(origins, dirs)
        return self._scene.test_occlusions(rays, tnear=0.0, tfar=tfar).numpy()

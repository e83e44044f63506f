"""The acceleration structures of one synthetic scene (open3d raycaster, per-corner normals, albedo lookup),
built once and reused for every camera that views the scene (`backend.data.synthetic.render`)."""

from __future__ import annotations

import numpy as np

from backend.data.synthetic import vec3 as v3
from backend.data.synthetic.normals import corner_normals
from backend.data.synthetic.raycast import Raycaster, make_rays
from backend.data.synthetic.scene import Scene
from backend.data.synthetic.shading import albedo_columns

__all__ = ["SceneRaycaster", "groups_of"]


def groups_of(geom: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """(geometry index, indices of the rays that hit it) for every geometry hit (misses, -1, left out)."""
    if len(geom) == 0:
        return []
    small = geom.astype(np.int16) if len(geom) and geom.max() < 32767 else geom
    order = np.argsort(small, kind="stable")  # radix sort for int16
    counts = np.bincount(geom + 1)
    ends = np.cumsum(counts)
    return [(g - 1, order[ends[g] - counts[g]:ends[g]]) for g in np.flatnonzero(counts) if g >= 1]


class SceneRaycaster:
    """The acceleration structures of one scene, built once and reused for every camera that views it."""

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self.n_supports = len(scene.supports)
        geometry, corners = [], []
        for s in scene.supports:  # supports are boxes: flat faces, no interpolation
            fn = np.asarray(s.mesh.face_normals, np.float32)
            geometry.append((np.asarray(s.mesh.vertices, np.float32), np.asarray(s.mesh.faces)))
            corners.append(np.repeat(fn[:, None, :], 3, axis=1))
        for o in scene.objects:
            r, t = np.asarray(o.pose[:3, :3], np.float64), np.asarray(o.pose[:3, 3], np.float64)
            geometry.append(((np.asarray(o.mesh.vertices) @ r.T + t).astype(np.float32), np.asarray(o.mesh.faces)))
            cn = corner_normals(o.mesh)
            corners.append(v3.stack(v3.transform(v3.columns(cn.reshape(-1, 3)), r)).reshape(-1, 3, 3))
        self.geometry = geometry  # world (vertices float32[V, 3], faces[F, 3]) per support, then per object
        self.materials = [s.material for s in scene.supports] + [o.material for o in scene.objects]
        self.instance = np.array([0] * self.n_supports + [o.instance_id for o in scene.objects] + [0], np.int32)  # -1 -> bg
        self.cls = np.array([0] * self.n_supports + [o.class_id for o in scene.objects] + [0], np.int32)
        self.world_to_local = [None] * self.n_supports + [np.linalg.inv(o.pose).astype(np.float32) for o in scene.objects]
        self.transparent = np.array([mat.transparent for mat in self.materials] + [False], bool)
        self.ior = np.array([mat.ior for mat in self.materials] + [1.0], np.float32)
        self.refraction = np.array([mat.refraction_strength for mat in self.materials] + [0.0], np.float32)
        self.tint = np.array([mat.tint for mat in self.materials] + [(1.0, 1.0, 1.0)], np.float32)
        self._offsets = np.cumsum([0] + [len(f) for _, f in geometry])[:-1].astype(np.int64)
        c = np.concatenate(corners) if corners else np.zeros((0, 3, 3), np.float32)
        # Rows: corner 0 (x, y, z) and the differences to corners 1 and 2, the terms of the interpolation in
        # `normals`; columns: the faces of all geometry.
        self._corners = np.ascontiguousarray(np.concatenate([c[:, 0], c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]], axis=1).T)
        self.all = Raycaster(geometry)
        opaque = [i for i, t in enumerate(self.transparent[:-1]) if not t]
        self._opaque_index = np.array(opaque + [-1], np.int64)
        self.opaque = Raycaster([geometry[i] for i in opaque]) if len(opaque) < len(geometry) else self.all
        glass = [i for i, t in enumerate(self.transparent[:-1]) if t]
        self.glass = Raycaster([geometry[i] for i in glass]) if glass else None

    def cast(self, origins: np.ndarray, dirs: np.ndarray, *, opaque_only: bool = False):
        """Cast rays; returns (t, geometry index into `self.geometry` (-1 = miss), triangle, uv)."""
        return self.cast_rays(make_rays(origins, dirs), opaque_only=opaque_only)

    def cast_rays(self, rays: np.ndarray, *, opaque_only: bool = False):
        """`cast` of rays packed as float32[N, 6] (`raycast.make_rays`)."""
        if opaque_only and self.opaque is not self.all:
            h = self.opaque.cast_rays(rays)
            return h.t, self._opaque_index[h.geometry], h.triangle, h.uv  # index -1 -> -1
        h = self.all.cast_rays(rays)
        return h.t, h.geometry, h.triangle, h.uv

    def normals(self, geom: np.ndarray, tri: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """Interpolated (smooth-shaded, creases kept) unit world normals at hits (geom >= 0), float32[N, 3]."""
        return v3.stack(self.normal_columns(geom, tri, uv))

    def normal_columns(self, geom: np.ndarray, tri: np.ndarray, uv: np.ndarray) -> v3.Cols:
        """`normals` as (x, y, z) columns."""
        c = np.take(self._corners, self._offsets[geom] + tri, axis=1)
        u, v = np.ascontiguousarray(uv[:, 0]), np.ascontiguousarray(uv[:, 1])
        cols = []
        for k in range(3):  # corner 0 + u (corner 1 - corner 0) + v (corner 2 - corner 0), per coordinate
            x = c[3 + k] * u
            x += c[k]
            x += c[6 + k] * v
            cols.append(x)
        scale = 1.0 / np.sqrt(np.maximum(v3.dot(cols, cols), np.float32(1e-18)))
        return tuple(x * scale for x in cols)

    def albedo(self, geom: np.ndarray, points: v3.Cols) -> tuple[v3.Cols, np.ndarray, np.ndarray]:
        """(albedo columns float32[N] x 3, specular float32[N], shininess float32[N]) at world points (columns)
        on `geom` (>= 0)."""
        n = len(geom)
        alb = tuple(np.empty(n, np.float32) for _ in range(3))
        spec = np.empty(n, np.float32)
        shin = np.empty(n, np.float32)
        for g, sel in groups_of(geom):
            w2l = self.world_to_local[g]
            p = v3.take(points, sel)
            local = p if w2l is None else v3.transform(p, w2l[:3, :3], w2l[:3, 3])
            mat = self.materials[g]
            for dst, src in zip(alb, albedo_columns(mat, local)):
                dst[sel] = src
            spec[sel], shin[sel] = mat.specular, mat.shininess
        return alb, spec, shin

"""Smooth-shading normals of a triangle mesh per face corner, as trimesh's `smooth_shaded` mesh has them.

The renderer interpolates these over each triangle (barycentric u, v of the hit): round shapes look round,
creases > 20 degrees and big flat facets stay sharp. Pure numpy on trimesh's own geometry functions.
"""

from __future__ import annotations

import weakref
from functools import lru_cache
from types import SimpleNamespace

import numpy as np
from trimesh import geometry as tm_geometry
from trimesh import graph as tm_graph
from trimesh import tol as tm_tol
from trimesh import triangles as tm_triangles

__all__ = ["corner_normals"]

_SMOOTH_ANGLE = np.radians(20)  # trimesh's smooth_shade crease angle
_CORNER_CACHE: dict[int, tuple[weakref.ref, int, np.ndarray]] = {}


def _smooth_corner_normals(mesh) -> np.ndarray:
    """Per-corner unit normals float32[F, 3, 3] of `mesh` as `mesh.smooth_shaded.vertex_normals` would give them
    (faces split into smooth patches at creases > 20 degrees, big flat facets kept flat, angle-weighted vertex
    normals per patch), in the original face order, without building the split mesh.

    The adjacency, crease angles and facet test are trimesh's own functions applied to plain arrays: the same
    numbers as the mesh's cached properties, without their cache bookkeeping and scipy.sparse set-up (most of
    the time on these small meshes); the adjacency depends on the faces only and is cached per topology."""
    faces = np.asarray(mesh.faces, np.int64)
    verts = np.asarray(mesh.vertices, np.float64)
    nf, nv = len(faces), len(verts)
    fn = np.asarray(mesh.face_normals, np.float64)
    tris = verts[faces]
    label = np.arange(nf)
    adj, adj_edges, unshared = _adjacency(faces.tobytes(), nf)
    if len(adj):
        arrays = SimpleNamespace(faces=faces, vertices=verts, face_adjacency=adj, face_adjacency_edges=adj_edges,
                                 face_adjacency_unshared=unshared,
                                 face_adjacency_angles=tm_geometry.vector_angle(fn[adj]))
        arrays.face_adjacency_radius, arrays.face_adjacency_span = tm_graph.face_adjacency_radius(arrays)
        smooth = adj[arrays.face_adjacency_angles < _SMOOTH_ANGLE]
        areas = tm_triangles.area(crosses=tm_triangles.cross(tris))
        facets = _big_facets(arrays, areas, float(areas.sum()) / 10.0)
        if facets:
            free = np.ones(nf, bool)
            free[np.concatenate(facets)] = False
            smooth = smooth[free[smooth].all(axis=1)]
        label = _components(nf, smooth)
        for k, f in enumerate(facets):
            label[f] = nf + k
    key = (label[:, None] * nv + faces).ravel()  # one smooth vertex per (patch, vertex)
    uniq, inv = np.unique(key, return_inverse=True)
    ang = tm_triangles.angles(tris)
    ok = np.einsum("ij,ij->i", fn, fn) > 0.5
    w = np.where(ok[:, None], ang, 0.0)
    if not ang[ok].all():  # thin faces with all-zero angles: equal weights where nothing else counts
        tot = np.bincount(inv, weights=w.ravel(), minlength=len(uniq))
        w = np.where(ok[:, None] & (tot[inv].reshape(-1, 3) <= 0), 1.0, w)
    acc = np.empty((len(uniq), 3))
    for c in range(3):
        acc[:, c] = np.bincount(inv, weights=(w * fn[:, None, c]).ravel(), minlength=len(uniq))
    acc /= np.maximum(np.linalg.norm(acc, axis=1, keepdims=True), 1e-12)
    return acc[inv].reshape(nf, 3, 3).astype(np.float32)


@lru_cache(maxsize=256)
def _adjacency(faces: bytes, n_faces: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """trimesh's face adjacency (pairs of faces sharing an edge), the shared edges and the two unshared vertices
    of every pair, for int64 faces given as bytes: a function of the topology alone, which the meshes of one
    procedural family share. Read-only arrays."""
    f = np.frombuffer(faces, np.int64).reshape(n_faces, 3)
    adj, edges = tm_graph.face_adjacency(faces=f, return_edges=True)
    pairs = SimpleNamespace(faces=f, face_adjacency=adj, face_adjacency_edges=edges)
    unshared = tm_graph.face_adjacency_unshared(pairs)
    for a in (adj, edges, unshared):
        a.setflags(write=False)
    return adj, edges, unshared


def _big_facets(arrays: SimpleNamespace, areas: np.ndarray, min_area: float) -> list[np.ndarray]:
    """The facets of `trimesh.graph.facets` (groups of >= 2 coplanar adjacent faces, by trimesh's radius / span
    test) whose area exceeds `min_area`, as sorted face index arrays."""
    radii, span = arrays.face_adjacency_radius, arrays.face_adjacency_span
    parallel = np.ones(len(radii), dtype=bool)
    nonzero = np.abs(span) > tm_tol.zero
    parallel[nonzero] = (radii[nonzero] / span[nonzero]) ** 2 > tm_tol.facet_threshold
    label = _components(len(areas), arrays.face_adjacency[parallel])
    size = np.bincount(label, minlength=len(areas))
    total = np.bincount(label, weights=areas, minlength=len(areas))
    # bincount sums in face order, ndarray.sum pairwise: decide the rare near-ties with the latter
    out = []
    for root in np.flatnonzero((size >= 2) & (total > min_area * (1 - 1e-9))):
        f = np.flatnonzero(label == root)
        if total[root] > min_area * (1 + 1e-9) or float(areas[f].sum()) > min_area:
            out.append(f)
    return out


def _components(n: int, edges: np.ndarray) -> np.ndarray:
    """Connected components of the graph on nodes 0..n-1 with undirected `edges` int[E, 2]: int64[n] labels, each
    the smallest node of its component (min-label propagation with pointer jumping; no scipy.sparse set-up)."""
    label = np.arange(n)
    if not len(edges):
        return label
    a, b = edges[:, 0], edges[:, 1]
    while True:
        low = np.minimum(label[a], label[b])
        new = label.copy()
        np.minimum.at(new, a, low)
        np.minimum.at(new, b, low)
        new = new[new]
        if np.array_equal(new, label):
            return label
        label = new


def corner_normals(mesh) -> np.ndarray:
    """`_smooth_corner_normals(mesh)`, cached per mesh object (and its content hash): objects shown in several
    frames, scene subsets and library models are computed once."""
    key, h = id(mesh), hash(mesh)
    hit = _CORNER_CACHE.get(key)
    if hit is not None and hit[0]() is mesh and hit[1] == h:
        return hit[2]
    cn = _smooth_corner_normals(mesh)
    cn.setflags(write=False)
    if len(_CORNER_CACHE) > 512:
        for k in [k for k, v in _CORNER_CACHE.items() if v[0]() is None] or list(_CORNER_CACHE)[:256]:
            _CORNER_CACHE.pop(k, None)
    _CORNER_CACHE[key] = (weakref.ref(mesh), h, cn)
    return cn

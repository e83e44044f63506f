"""Per-corner smooth normals: identical to the same construction on trimesh's cached mesh properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from backend.data.synthetic.normals import _components, _smooth_corner_normals, corner_normals
from backend.data.synthetic.objects import FAMILIES, make_object


def _reference(mesh) -> np.ndarray:
    """The construction on the mesh's own (cached) properties and scipy's components."""
    faces = np.asarray(mesh.faces, np.int64)
    nf, nv = len(faces), len(mesh.vertices)
    fn = np.asarray(mesh.face_normals, np.float64)
    label = np.arange(nf)
    adj = mesh.face_adjacency
    if len(adj):
        adj = adj[mesh.face_adjacency_angles < np.radians(20)]
        areas = np.asarray(mesh.area_faces)
        facets = [f for f in mesh.facets if float(areas[f].sum()) > float(areas.sum()) / 10.0]
        if facets:
            free = np.ones(nf, bool)
            free[np.concatenate(facets)] = False
            adj = adj[free[adj].all(axis=1)]
        graph = coo_matrix((np.ones(len(adj), np.int8), (adj[:, 0], adj[:, 1])), shape=(nf, nf))
        label = connected_components(graph, directed=False)[1]
        for k, f in enumerate(facets):
            label[f] = nf + k
    uniq, inv = np.unique((label[:, None] * nv + faces).ravel(), return_inverse=True)
    ang = np.asarray(mesh.face_angles, np.float64)
    ok = np.einsum("ij,ij->i", fn, fn) > 0.5
    w = np.where(ok[:, None], ang, 0.0)
    if not ang[ok].all():
        tot = np.bincount(inv, weights=w.ravel(), minlength=len(uniq))
        w = np.where(ok[:, None] & (tot[inv].reshape(-1, 3) <= 0), 1.0, w)
    acc = np.stack([np.bincount(inv, weights=(w * fn[:, None, c]).ravel(), minlength=len(uniq)) for c in range(3)], 1)
    acc /= np.maximum(np.linalg.norm(acc, axis=1, keepdims=True), 1e-12)
    return acc[inv].reshape(nf, 3, 3).astype(np.float32)


@pytest.mark.parametrize("family", FAMILIES)
def test_corner_normals_match_the_reference_construction(family):
    rng = np.random.default_rng(11)
    for _ in range(4):  # several members share a topology: the cached adjacency must fit each of them
        mesh = make_object(family, rng)
        if rng.random() < 0.5:
            mesh.apply_scale(float(rng.uniform(0.6, 0.9)))
        assert np.array_equal(_smooth_corner_normals(mesh.copy()), _reference(mesh.copy()))


def test_corner_normals_are_cached_per_mesh_and_flat_on_boxes():
    box = make_object("box", np.random.default_rng(0))
    cn = corner_normals(box)
    assert corner_normals(box) is cn and not cn.flags.writeable
    assert np.allclose(cn, np.asarray(box.face_normals)[:, None, :], atol=1e-6)  # big flat sides stay flat


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 60), data=st.data())
def test_components_partition_like_scipy(n, data):
    edges = np.array(data.draw(st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)), max_size=80)),
                     np.int64).reshape(-1, 2)
    label = _components(n, edges)
    graph = coo_matrix((np.ones(len(edges), np.int8), (edges[:, 0], edges[:, 1])), shape=(n, n))
    ref = connected_components(graph, directed=False)[1]
    assert np.array_equal(label[:, None] == label[None, :], ref[:, None] == ref[None, :])
    for root in np.unique(label):  # each label is its component's smallest node
        assert root == np.flatnonzero(label == root).min()

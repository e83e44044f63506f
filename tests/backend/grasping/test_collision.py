"""Collision geometry from the generator's meshes: convex stays one hull, concave is split and stays hollow."""

from __future__ import annotations

import numpy as np
import trimesh

from backend.data.synthetic.objects import make_object
from backend.grasping.collision import convex_pieces, mass_properties


def _inside_any(pieces, point) -> bool:
    return any(trimesh.convex.convex_hull(p).contains([point])[0] for p in pieces)


def test_convex_mesh_is_its_own_hull():
    box = trimesh.creation.box(extents=(0.05, 0.06, 0.07))
    pieces = convex_pieces(box)
    assert len(pieces) == 1
    assert abs(trimesh.convex.convex_hull(pieces[0]).volume - box.volume) < 1e-9


def test_glass_is_split_and_its_cavity_stays_empty():
    glass = make_object("glass", np.random.default_rng(3))
    pieces = convex_pieces(glass)
    assert len(pieces) > 4
    lo, hi = glass.bounds
    cavity = np.array([0.0, 0.0, lo[2] + 0.7 * (hi[2] - lo[2])])  # on the axis, well above the base
    assert not glass.contains([cavity])[0]
    assert not _inside_any(pieces, cavity)
    assert _inside_any([glass.convex_hull.vertices], cavity)  # the plain hull would have filled it
    # The pieces cover the material and not much more.
    total = sum(trimesh.convex.convex_hull(p).volume for p in pieces)
    assert glass.volume <= total < 3.0 * glass.volume


def test_mug_handle_is_separate_and_cached():
    mug = make_object("mug", np.random.default_rng(0))
    a = convex_pieces(mug)
    b = convex_pieces(mug)
    assert a is b  # same content -> cached decomposition
    assert len(a) >= 2


def test_mass_from_density_is_clamped():
    glass = make_object("glass", np.random.default_rng(3))
    m, com = mass_properties(glass, "glass")
    assert 0.03 <= m <= 1.0
    assert np.isclose(m, np.clip(glass.volume * 2500.0, 0.03, 1.0))
    assert np.all(com >= glass.bounds[0]) and np.all(com <= glass.bounds[1])
    heavy, _ = mass_properties(trimesh.creation.box(extents=(0.3, 0.3, 0.3)), "stone")
    assert heavy == 1.0

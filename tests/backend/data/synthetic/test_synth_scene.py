"""Placement: objects rest on the support or on each other and never interpenetrate."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from backend.data.synthetic.builder import build_scene, build_supports
from backend.data.synthetic.domains import domain_config
from backend.data.synthetic.objects import make_object
from backend.data.synthetic.raycast import Raycaster
from backend.data.synthetic.scene import _HeightMap, place_objects, rest_rotation


@pytest.mark.parametrize("domain, seed", [("clutter", 0), ("bin", 3)])
def test_dense_piles_do_not_interpenetrate(domain, seed):
    scene = build_scene(domain_config(domain), np.random.default_rng(seed))
    assert len(scene.objects) >= 6
    meshes = [o.world_mesh() for o in scene.objects]
    rng = np.random.default_rng(0)
    for i, mi in enumerate(meshes):
        pts = trimesh.sample.volume_mesh(mi, 400) if mi.is_watertight else mi.sample(400)
        pts = pts[rng.permutation(len(pts))[:150]]
        for j, mj in enumerate(meshes):
            if i == j or not mj.is_watertight:
                continue
            lo, hi = mj.bounds
            near = np.all((pts > lo) & (pts < hi), axis=1)
            if near.any():
                inside = mj.contains(pts[near])
                # a point 2 mm deep would be an interpenetration; contact-level overlaps are not sampled
                assert inside.sum() <= 1, f"{scene.objects[i].family} is inside {scene.objects[j].family}"


def test_objects_rest_on_the_support_or_on_others():
    rng = np.random.default_rng(2)
    supports, support_z, _ = build_supports("table", rng)
    cands = []
    for fam in ["box", "can", "sphere", "bowl", "box", "can", "mug", "torus"]:
        m = make_object(fam, rng)
        cands.append((m, rest_rotation(m, rng, lie_down=False, tumble=False)))
    placed = place_objects(cands, supports, rng, center=np.array([0, 0, support_z]), half_extent=(0.16, 0.12),
                           support_z=support_z)
    assert len(placed) >= 6
    world = []
    for idx, pose in placed:
        m = cands[idx][0].copy()
        m.apply_transform(pose)
        world.append(m)
    on_table = 0
    for k, m in enumerate(world):
        assert m.bounds[0, 2] >= support_z - 1e-6  # nothing sinks into the table
        on_table += m.bounds[0, 2] - support_z < 2e-3
        # Resting: straight below some point of its surface, within 3 mm, is the table or an earlier object.
        below = Raycaster([s.mesh for s in supports] + world[:k])
        pts = m.sample(3000, seed=k)
        gap = below.cast(pts, np.tile([0.0, 0.0, -1.0], (len(pts), 1))).t
        assert np.min(gap) < 3e-3, f"object {k} floats {np.min(gap) * 1000:.1f} mm above what is under it"
    assert on_table >= 2


def test_scene_is_a_pure_function_of_the_rng():
    cfg = domain_config("tabletop")
    a = build_scene(cfg, np.random.default_rng(11))
    b = build_scene(cfg, np.random.default_rng(11))
    assert a.describe() == b.describe()
    assert [o.material for o in a.objects] == [o.material for o in b.objects]
    sub = a.subset(2)
    assert len(sub.objects) == min(2, len(a.objects)) and len(a.objects) >= 2


def test_height_map_cast_on_demand_equals_the_whole_grid_cast_at_once():
    supports, support_z, _ = build_supports("bin", np.random.default_rng(4))
    hm = _HeightMap(supports, np.array([0.02, -0.01, support_z]), np.array([0.3, 0.25]), 0.002)
    nx, ny = hm.h.shape
    assert np.isnan(hm.h).all()  # nothing cast before it is needed
    part = hm.window(40, 90, 100, 130).copy()
    hm.window(60, 200, 110, 170)  # overlaps the first window: only the missing cells are cast
    whole = hm.window(0, nx, 0, ny)
    gx, gy = np.meshgrid(hm._x, hm._y, indexing="ij")
    t = Raycaster([s.mesh for s in supports]).cast(np.c_[gx.ravel(), gy.ravel(), np.full(gx.size, 20.0)],
                                                  np.tile([0.0, 0.0, -1.0], (gx.size, 1))).t
    ref = np.where(np.isfinite(t), 20.0 - t, -np.inf).reshape(nx, ny)
    assert np.array_equal(whole, ref) and np.array_equal(part, ref[40:90, 100:130])
    assert np.isfinite(ref).any() and (ref > support_z - 0.05).any()

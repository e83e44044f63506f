"""Column maths (`vec3`) and packed rays: bit-identical to the (N, 3) numpy expressions they replace."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.data.synthetic import vec3 as v3
from backend.data.synthetic.objects import make_object
from backend.data.synthetic.raycast import Raycaster, make_rays


def _points(seed: int, n: int, scale: float = 3.0) -> np.ndarray:
    return (np.random.default_rng(seed).standard_normal((n, 3)) * scale).astype(np.float32)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(0, 2000))
def test_transform_rounds_like_the_row_expression(seed, n):
    p = _points(seed, n)
    rng = np.random.default_rng(seed + 1)
    r = rng.standard_normal((3, 3)).astype(np.float32)
    t = rng.standard_normal(3).astype(np.float32)
    ref = p[:, 0:1] * r[:, 0]  # the renderer's former (N, 3) formula
    ref += p[:, 1:2] * r[:, 1]
    ref += p[:, 2:3] * r[:, 2]
    ref += t
    assert np.array_equal(v3.stack(v3.transform(v3.columns(p), r, t)), ref)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(0, 2000))
def test_dot_equals_einsum(seed, n):
    a, b = _points(seed, n), _points(seed + 7, n, 0.5)
    assert np.array_equal(v3.dot(v3.columns(a), v3.columns(b)), np.einsum("ij,ij->i", a, b))


def test_columns_pack_stack_and_pick_round_trip():
    p = _points(0, 1000)
    cols = v3.columns(p)
    assert all(c.flags.c_contiguous and c.dtype == np.float32 for c in cols)
    assert np.array_equal(v3.stack(cols), p)
    assert np.array_equal(v3.pack(list(cols) + list(cols)), np.concatenate([p, p], axis=1))
    assert v3.pack([np.zeros(0, np.float32)] * 6).shape == (0, 6)
    idx = np.flatnonzero(np.random.default_rng(1).random(1000) < 0.3)
    assert np.array_equal(v3.stack(v3.take(cols, idx)), p[idx])
    assert np.array_equal(v3.rows(p, idx), p[idx])
    everything = np.arange(1000)
    assert v3.pick(cols, everything) is cols and v3.pick_rows(p, everything) is p


def test_packed_rays_give_the_same_hits_as_origins_and_directions():
    mesh = make_object("torus", np.random.default_rng(3))
    rc = Raycaster([mesh])
    rng = np.random.default_rng(4)
    origins = (rng.standard_normal((500, 3)) * 0.2 + [0, 0, 0.5]).astype(np.float32)
    dirs = (-origins + rng.standard_normal((500, 3)) * 0.02).astype(np.float32)
    rays = make_rays(origins, dirs)
    assert np.array_equal(rays, np.concatenate([origins, dirs], axis=1))
    assert np.array_equal(make_rays(origins[0], dirs)[:, :3], np.broadcast_to(origins[0], (500, 3)))
    assert np.array_equal(make_rays(origins.astype(np.float64), dirs), rays)
    a, b = rc.cast(origins, dirs), rc.cast_rays(rays)
    assert a.hit.any() and np.array_equal(a.t, b.t) and np.array_equal(a.triangle, b.triangle)
    assert np.array_equal(rc.occluded(origins, dirs, tfar=0.9), rc.occluded_rays(rays, tfar=0.9))

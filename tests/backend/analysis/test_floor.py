"""The same-domain floor test (pure maths) and the valid-token selection that feeds it."""

import numpy as np
import pytest
import torch

from backend.analysis.cka import CovarianceAccumulator, PairedAccumulator
from backend.analysis.floor import shift_test
from backend.analysis.images import draw_domain_subsets, size_warnings
from backend.analysis.taps import select_tokens, token_batch
from backend.errors import DatasetError
from backend.models.preprocess import geometry


def test_only_a_shift_beyond_the_seed_noise_counts():
    rng = np.random.default_rng(0)
    floor = 0.99 + rng.normal(0, 0.003, (12, 5))
    rho = 0.99 + rng.normal(0, 0.003, (12, 5))
    rho[0] -= 0.10  # block 0 really differs; the others are the floor plus noise
    rho[1] -= 0.002  # a shift smaller than the noise: not distinguishable
    t = shift_test(rho, floor)
    assert t.shifted[0] is True and not any(t.shifted[1:])
    assert t.shift[0] == pytest.approx(np.mean(floor[0] - rho[0]))
    assert t.shift_std[0] == pytest.approx(np.std(floor[0] - rho[0], ddof=1))
    assert all(q >= p for p, q in zip(t.p_value, t.p_holm))  # Holm never makes a p smaller
    assert "Holm across the 12 blocks" in t.description


def test_a_similarity_above_the_floor_is_no_shift_and_one_seed_cannot_be_tested():
    floor = np.full((3, 4), 0.9) + np.arange(4) * 1e-3
    assert shift_test(floor + 0.05, floor).shifted == (False, False, False)
    one = shift_test(np.full((3, 1), 0.5), np.full((3, 1), 0.9))
    assert one.shifted == (None, None, None) and one.p_value == (None, None, None)
    with pytest.raises(ValueError, match="blocks, seeds"):
        shift_test(np.ones((3, 2)), np.ones((3, 3)))


def test_padding_patches_are_dropped():
    geo = geometry((480, 640), 384)  # 4:3 -> 288 x 384 resized, 24 x 24 grid of 16 px patches
    idx = select_tokens(geo, 16, tokens="valid", keep=None, seed=0, stream=0, image=0)
    assert len(idx) == 18 * 24 and idx.max() == 17 * 24 + 23  # rows 18..23 lie wholly in the padding
    assert len(select_tokens(geo, 16, tokens="all", keep=None, seed=0, stream=0, image=0)) == 576
    odd = geometry((470, 640), 384)  # 282 px of image: row 17 is part image, part padding, and is kept
    assert len(select_tokens(odd, 16, tokens="valid", keep=None, seed=0, stream=0, image=0)) == 18 * 24
    sub = select_tokens(geo, 16, tokens="valid", keep=50, seed=1, stream=0, image=3)
    assert len(sub) == 50 and set(sub) <= set(idx)
    square = select_tokens(geometry((64, 64), 384), 16, tokens="valid", keep=None, seed=0, stream=0, image=0)
    assert token_batch([square, square], 576).index is None  # nothing dropped: no gather at all


def test_masked_rows_add_nothing_whatever_they_hold():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(2, 10, 6))
    mask = np.ones((2, 10))
    mask[0, 7:] = 0
    mask[1, 4:] = 0
    garbage = x.copy()
    garbage[mask == 0] = 1e3 * rng.normal(size=(int((mask == 0).sum()), 6))
    a, b, ref = (CovarianceAccumulator(6) for _ in range(3))
    a.update(x, mask=mask)
    b.update(garbage, mask=mask)
    ref.update(np.concatenate([x[0, :7], x[1, :4]]))
    for acc in (a, b):
        assert torch.allclose(acc.covariance(), ref.covariance(), atol=1e-9)
        assert float(acc.n[0]) == 11
    pa, pref = PairedAccumulator(6, 6), PairedAccumulator(6, 6)
    pa.update(garbage, garbage[..., ::-1].copy(), mask=mask)
    rows = np.concatenate([x[0, :7], x[1, :4]])
    pref.update(rows, rows[:, ::-1].copy())
    for debiased in (False, True):
        assert pa.cka(debiased=debiased) == pytest.approx(pref.cka(debiased=debiased), abs=1e-9)


def test_domain_subsets_are_disjoint_and_independent_when_the_data_allows():
    subs = draw_domain_subsets(100, 50, 8, (42, 123, 456))
    assert subs.size == 8 and subs.independent
    for a, b in zip(subs.a, subs.b):
        assert not set(a) & set(b)
    assert not set(subs.a[0]) & set(subs.a[1]) and not set(subs.t[0]) & set(subs.t[2])
    small = draw_domain_subsets(20, 6, 8, (42, 123))
    assert small.size == 6 and not small.independent  # n = min(8, 20 // 2, 6)
    assert all(not set(a) & set(b) for a, b in zip(small.a, small.b))
    with pytest.raises(DatasetError, match="4 source images"):
        draw_domain_subsets(3, 10, 8, (42,))


def test_size_mismatch_names_both_sets():
    assert size_warnings({(480, 640)}, {(480, 640)}, source="a", target="b") == []
    w = size_warnings({(120, 160)}, {(480, 640)}, source="natural", target="bin")
    assert len(w) == 1 and "resolution" in w[0] and "160x120" in w[0] and "640x480" in w[0] and "bin" in w[0]
    assert "aspect" in size_warnings({(480, 480)}, {(480, 640)}, source="a", target="b")[0]

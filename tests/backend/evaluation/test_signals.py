"""Label-free signals on hand-made cases with a known answer, and their validation maths."""

from __future__ import annotations

import numpy as np
import pytest

from backend.errors import PromptError
from backend.evaluation.signals import (bootstrap_ci, confidence, depth_boundary_agreement, depth_discontinuities,
                                        depth_spread, disagreement, jitter_agreement, jitter_points,
                                        precision_at_worst, spearman_rho, stability)


def _square(h=40, w=40, y0=10, y1=30, x0=10, x1=30):
    m = np.zeros((h, w), bool)
    m[y0:y1, x0:x1] = True
    return m


def test_mask_exactly_on_a_depth_step_has_boundary_agreement_one():
    m = _square()
    depth = np.full(m.shape, 1.0, np.float32)
    depth[m] = 0.8  # the object stands 20 cm in front of the background
    assert depth_boundary_agreement(m, depth) == 1.0


def test_mask_on_flat_depth_has_boundary_agreement_zero_and_shifted_mask_partial():
    m = _square()
    flat = np.full(m.shape, 1.0, np.float32)
    assert depth_boundary_agreement(m, flat) == 0.0
    depth = flat.copy()
    depth[m] = 0.8
    shifted = np.roll(m, 5, axis=1)  # half its left/right edges now off the step
    v = depth_boundary_agreement(shifted, depth)
    assert 0.0 < v < 1.0


def test_boundary_agreement_ignores_missing_depth():
    m = _square()
    depth = np.full(m.shape, 1.0, np.float32)
    depth[m] = 0.8
    depth[:, :20] = 0.0  # the left half of the frame has no depth (e.g. glass): only the right half counts
    assert depth_boundary_agreement(m, depth) == 1.0
    assert np.isnan(depth_boundary_agreement(m, np.zeros_like(depth)))


def test_discontinuities_mark_both_sides_of_a_step_only():
    depth = np.ones((6, 8), np.float32)
    depth[:, 4:] = 2.0
    disc = depth_discontinuities(depth)
    assert disc[:, 3].all() and disc[:, 4].all() and disc.sum() == 12
    noisy = np.ones((6, 8)) + 0.001 * np.arange(8)  # a gentle slope is no discontinuity
    assert not depth_discontinuities(noisy).any()


def test_depth_spread_constant_object_is_zero_and_robust_to_outliers():
    m = _square()
    depth = np.full(m.shape, 0.7, np.float32)
    assert depth_spread(m, depth) == 0.0
    depth[10, 10] = 5.0  # one flying pixel does not move the MAD
    depth[11, 11] = 0.0  # missing depth is ignored
    assert depth_spread(m, depth) == pytest.approx(0.0, abs=1e-7)
    leaked = np.full(m.shape, 0.7, np.float32)
    leaked[m & (np.arange(40)[None, :] >= 20)] = 1.7  # half the mask leaked onto a wall 1 m behind
    assert depth_spread(m, leaked) == pytest.approx(0.5, abs=1e-6)
    assert np.isnan(depth_spread(m, np.zeros_like(depth)))


def test_jitter_of_a_perfect_predictor_is_one_and_points_are_seeded_interior():
    gt = _square()
    point = np.array([20.0, 20.0])
    perfect = lambda p: gt if gt[int(p[1]), int(p[0])] else np.zeros_like(gt)  # noqa: E731
    assert jitter_agreement(perfect, gt, point, k=4, seed=3) == 1.0
    pts = jitter_points(gt, point, k=4, seed=3)
    assert pts.shape == (4, 2) and gt[pts[:, 1].astype(int), pts[:, 0].astype(int)].all()
    np.testing.assert_array_equal(pts, jitter_points(gt, point, k=4, seed=3))
    assert not np.array_equal(pts, jitter_points(gt, point, k=4, seed=4))
    # a predictor that gives half the object wherever it is clicked agrees 0.5 with the whole object
    half = gt & (np.arange(40)[None, :] < 20)
    assert jitter_agreement(lambda p: half, gt, point, k=4, seed=0) == pytest.approx(0.5)
    assert jitter_agreement(perfect, np.zeros_like(gt), point) == 0.0
    with pytest.raises(PromptError):
        jitter_points(gt, point, k=0)


def test_stability_and_disagreement_known_values():
    logits = np.full((10, 10), -5.0)
    logits[2:8, 2:8] = 5.0  # a crisp mask: the same at +1 and -1
    assert stability(logits) == 1.0
    soft = np.zeros((10, 10)) - 5.0
    soft[0:10, 0:5] = 0.5  # above -1 but not above +1
    soft[0:10, 0:2] = 3.0
    assert stability(soft) == pytest.approx(20 / 50)
    a, b = _square(), _square(x0=20, x1=40)
    assert disagreement(a, a) == 0.0
    assert disagreement(a, b) == pytest.approx(1 - 200 / 600)


def test_confidence_orients_signals_and_rejects_unknown():
    np.testing.assert_array_equal(confidence("depth_spread", [0.1, 0.2]), [-0.1, -0.2])
    np.testing.assert_array_equal(confidence("jitter", [0.1, 0.2]), [0.1, 0.2])
    with pytest.raises(PromptError, match="unknown signal"):
        confidence("magic", [1.0])


def test_precision_at_worst_and_spearman_on_planted_order():
    rng = np.random.default_rng(0)
    iou = rng.uniform(0, 1, 200)
    assert spearman_rho(iou, iou) == pytest.approx(1.0)
    assert precision_at_worst(iou, iou) == 1.0
    assert precision_at_worst(-iou, iou) == 0.0
    chance = np.mean([precision_at_worst(rng.uniform(size=200), iou) for _ in range(200)])
    assert 0.05 < chance < 0.15  # about the fraction
    lo, hi = bootstrap_ci(spearman_rho, iou, iou + rng.normal(0, 0.2, 200), n_boot=200, seed=1)
    assert 0.5 < lo < hi < 1.0

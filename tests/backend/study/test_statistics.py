"""Paired t-tests, confidence intervals and Holm–Bonferroni against scipy/statsmodels definitions."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from backend.study.statistics import compare_to_reference, holm, mean_ci, paired_ttest


def test_paired_ttest_matches_scipy_and_ci_matches_t_interval():
    rng = np.random.default_rng(0)
    a = rng.normal(0.7, 0.02, 5)
    b = a - 0.01 + rng.normal(0, 0.005, 5)
    t = paired_ttest(a, b)
    ref = stats.ttest_rel(a, b)
    assert t.t == pytest.approx(ref.statistic) and t.p == pytest.approx(ref.pvalue)
    d = a - b
    half = stats.t.ppf(0.975, 4) * d.std(ddof=1) / np.sqrt(5)
    assert t.diff.low == pytest.approx(d.mean() - half) and t.diff.high == pytest.approx(d.mean() + half)


def test_degenerate_cases():
    assert paired_ttest([1, 2, 3], [1, 2, 3]).p == 1.0
    assert paired_ttest([2, 3, 4], [1, 2, 3]).p == 0.0
    with pytest.raises(ValueError, match="at least 2"):
        paired_ttest([1], [2])
    with pytest.raises(ValueError, match="length"):
        paired_ttest([1, 2], [1, 2, 3])
    assert mean_ci([0.5]).low == 0.5


def test_holm_step_down():
    p = [0.01, 0.04, 0.03, 0.5]
    reject, adj = holm(p)
    # sorted 0.01, 0.03, 0.04, 0.5 -> x4, x3, x2, x1 with running max
    assert adj.tolist() == pytest.approx([0.04, 0.09, 0.09, 0.5])
    assert reject.tolist() == [True, False, False, False]


def test_compare_to_reference_family():
    scores = {"repsam": [0.80, 0.82, 0.81, 0.83, 0.80], "lora": [0.70, 0.71, 0.72, 0.70, 0.71],
              "vera": [0.79, 0.83, 0.80, 0.84, 0.79]}
    res = {r.name: r for r in compare_to_reference(scores, "repsam")}
    assert set(res) == {"repsam vs lora", "repsam vs vera"}
    assert res["repsam vs lora"].significant and not res["repsam vs vera"].significant
    assert res["repsam vs lora"].p_holm == pytest.approx(min(1.0, 2 * min(r.p for r in res.values())))


def test_frame_bootstrap_ci_resamples_frames_not_instances():
    from backend.study.statistics import frame_bootstrap_ci

    rng = np.random.default_rng(1)
    # 40 frames of 8 instances; each frame's instances share a frame-level offset (correlated within a frame)
    offsets = rng.normal(0, 0.15, 40)
    frames = np.repeat(np.arange(40), 8)
    values = 0.6 + offsets[frames] + rng.normal(0, 0.02, frames.size)
    ci = frame_bootstrap_ci(values, frames)
    assert ci.n == 40 and ci.low < values.mean() < ci.high
    # treating the 320 instances as independent understates the uncertainty several-fold
    naive = mean_ci(values)
    assert (ci.high - ci.low) > 2 * (naive.high - naive.low)
    # and the interval covers the frame-level truth (0.6) that the naive one misses far more often
    assert ci.low < 0.6 + offsets.mean() + 0.05 and ci.high > 0.6 + offsets.mean() - 0.05


def test_frame_bootstrap_ci_degenerate_and_bad_input():
    from backend.study.statistics import frame_bootstrap_ci

    one = frame_bootstrap_ci([0.2, 0.4], [7, 7])  # a single frame: no spread to resample
    assert (one.low, one.mean, one.high, one.n) == (pytest.approx(0.3), pytest.approx(0.3), pytest.approx(0.3), 1)
    with pytest.raises(ValueError, match="equal, non-zero"):
        frame_bootstrap_ci([0.1, 0.2], [0])
    with pytest.raises(ValueError, match="equal, non-zero"):
        frame_bootstrap_ci([], [])


def test_paired_frame_bootstrap_pairs_frames_and_averages_domains():
    from backend.study.statistics import frame_bootstrap_ci, paired_frame_bootstrap

    rng = np.random.default_rng(2)
    frames = np.repeat(np.arange(40), 6)
    hard = rng.normal(0, 0.2, 40)[frames]  # frame difficulty, shared by both methods on the same frames
    a = 0.5 + hard + rng.normal(0, 0.01, frames.size)
    b = a - 0.02 + rng.normal(0, 0.01, frames.size)  # b is 2 points worse on every frame
    one = paired_frame_bootstrap([(a - b, frames)])
    assert one.mean == pytest.approx(np.mean(a - b)) and one.n_frames == 40
    assert 0 < one.low < 0.02 < one.high and one.p < 0.01
    # pairing removes the frame difficulty: unpaired intervals of a and b overlap, the paired one excludes 0
    ca, cb = frame_bootstrap_ci(a, frames), frame_bootstrap_ci(b, frames)
    assert ca.low < cb.high
    # two domains: the statistic is the plain mean of the per-domain pooled means (as the tables average them)
    other = (np.full(12, -0.04), np.repeat(np.arange(4), 3))
    two = paired_frame_bootstrap([(a - b, frames), other])
    assert two.mean == pytest.approx((np.mean(a - b) - 0.04) / 2) and two.n_frames == 44
    same = paired_frame_bootstrap([(np.zeros(10), np.arange(10))])
    assert same.p == 1.0 and same.low == same.high == 0.0
    with pytest.raises(ValueError, match="equal, non-zero"):
        paired_frame_bootstrap([(np.zeros(3), np.arange(2))])


def test_paired_ttest_tests_near_identical_pairs_instead_of_calling_them_infinite():
    from scipy import stats as st

    a = np.array([0.5, 0.6, 0.7, 0.55])
    b = a - np.array([1e-9, 2e-9, 1.5e-9, 1.2e-9])  # float noise of near-identical runs, not a constant shift
    t = paired_ttest(a, b)
    assert np.isfinite(t.t) and 0 < t.p < 1
    assert t.p == pytest.approx(st.ttest_rel(a, b).pvalue)
    assert paired_ttest(a, a - 0.25).p == 0.0  # an exactly constant difference is still called so


def test_trend_test_recovers_a_known_slope_and_mde_matches_a_simulation():
    from backend.study.statistics import linear_trend_test, min_detectable_effect, paired_effect_size

    rng = np.random.default_rng(0)
    lam = [0.0, 0.25, 0.5, 1.0]
    y = 0.55 - 0.04 * np.array(lam)[None, :] + rng.normal(0, 0.004, size=(5, 4))
    tr = linear_trend_test(lam, y)
    assert tr.slope.mean == pytest.approx(-0.04, abs=0.006) and tr.p < 0.01 and len(tr.slopes) == 5
    flat = linear_trend_test(lam, 0.55 + rng.normal(0, 0.004, size=(5, 4)))
    assert flat.p > 0.05 or abs(flat.slope.mean) < 0.01
    with pytest.raises(ValueError, match="doses"):
        linear_trend_test(lam, y[:, :3])
    # the MDE: a true effect of that size is detected in ~80 % of simulated 10-seed studies
    sd, n = 0.01, 10
    mde = min_detectable_effect(sd, n)
    hits = sum(paired_ttest(rng.normal(mde, sd, n), np.zeros(n)).p < 0.05 for _ in range(2000))
    assert 0.74 < hits / 2000 < 0.86
    assert min_detectable_effect(sd, n, alpha=0.005) > mde and min_detectable_effect(sd, 1) is None
    assert paired_effect_size([1, 2, 3], [0, 0, 0]) == pytest.approx(2.0) and paired_effect_size([1], [0]) is None

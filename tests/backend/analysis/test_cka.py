"""Property tests of the CKA maths: invariances, agreement of forms, streaming == batch, domain CKA behaviour."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import ortho_group

from backend.analysis.cka import (CovarianceAccumulator, MinibatchCKA, PairedAccumulator, cka_features, cka_gram,
                                  domain_cka, gram_linear, linear_cka, mean_shift, minibatch_cka)

torch.set_num_threads(1)
FAST = settings(max_examples=15, deadline=None)


def _data(seed: int, n: int, p: int, q: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, p)) * rng.uniform(0.5, 3, size=p) + rng.normal(size=p)
    y = x @ rng.normal(size=(p, q)) + rng.normal(size=(n, q)) * rng.uniform(0.1, 2)
    return x, y


shapes = st.tuples(st.integers(0, 10_000), st.integers(6, 40), st.integers(1, 12), st.integers(1, 12))


@FAST
@given(shapes, st.booleans())
def test_self_similarity_is_one(sh, debiased):
    x, _ = _data(*sh)
    assert linear_cka(x, x, debiased=debiased) == pytest.approx(1.0, abs=1e-9)


@FAST
@given(shapes, st.booleans(), st.floats(0.01, 100.0))
def test_invariant_to_orthogonal_transform_and_isotropic_scaling(sh, debiased, scale):
    x, y = _data(*sh)
    q = ortho_group.rvs(x.shape[1], random_state=sh[0]) if x.shape[1] > 1 else np.array([[-1.0]])
    base = linear_cka(x, y, debiased=debiased)
    assert linear_cka(scale * x @ q, y, debiased=debiased) == pytest.approx(base, abs=1e-8)
    assert linear_cka(x, y * scale + 7.0, debiased=debiased) == pytest.approx(base, abs=1e-8)  # and translation


@FAST
@given(shapes, st.booleans())
def test_symmetric_and_gram_form_equals_feature_form(sh, debiased):
    x, y = _data(*sh)
    a = cka_features(x, y, debiased=debiased)
    assert cka_features(y, x, debiased=debiased) == pytest.approx(a, abs=1e-10)
    assert cka_gram(gram_linear(x), gram_linear(y), debiased=debiased) == pytest.approx(a, abs=1e-9)
    if not debiased:
        assert 0.0 <= a <= 1.0 + 1e-12


@FAST
@given(shapes, st.booleans(), st.integers(1, 5))
def test_streaming_paired_equals_batch(sh, debiased, chunks):
    x, y = _data(*sh)
    x, y = x + 1e3, y - 50.0  # large offsets: the shift keeps the streamed moments exact
    acc = PairedAccumulator(x.shape[1], y.shape[1])
    for part in np.array_split(np.arange(len(x)), chunks):
        if len(part):
            acc.update(x[part], y[part])
    assert float(acc.cka(debiased=debiased)[0]) == pytest.approx(cka_features(x, y, debiased=debiased), abs=1e-7)


def test_replicate_weights_select_image_subsets():
    rng = np.random.default_rng(3)
    x, y = rng.normal(size=(6, 10, 5)), rng.normal(size=(6, 10, 4))  # 6 images of 10 tokens
    w = np.array([[1, 0, 1, 1, 0, 1], [0, 1, 1, 0, 1, 1.0]])
    pa, ca = PairedAccumulator(5, 4, replicates=2), CovarianceAccumulator(5, replicates=2)
    for b in (slice(0, 4), slice(4, 6)):
        pa.update(x[b], y[b], weights=w[:, b])
        ca.update(x[b], weights=w[:, b])
    for r in range(2):
        keep = w[r] > 0
        xs, ys = x[keep].reshape(-1, 5), y[keep].reshape(-1, 4)
        for d in (False, True):
            assert pa.cka(debiased=d)[r] == pytest.approx(cka_features(xs, ys, debiased=d), abs=1e-9)
        assert ca.covariance()[r].numpy() == pytest.approx(np.cov(xs.T, bias=True), abs=1e-10)
        assert ca.mean()[r].numpy() == pytest.approx(xs.mean(0), abs=1e-12)


def test_debiased_near_zero_for_independent_features_while_biased_is_not():
    rng = np.random.default_rng(0)
    biased, debiased = [], []
    for _ in range(20):
        x, y = rng.normal(size=(40, 30)), rng.normal(size=(40, 30))
        biased.append(linear_cka(x, y))
        debiased.append(linear_cka(x, y, debiased=True))
    assert np.mean(biased) > 0.4  # finite-n bias of the biased estimator at p ~ n
    assert abs(np.mean(debiased)) < 0.03


def test_minibatch_cka_one_batch_is_debiased_and_stream_matches():
    x, y = _data(1, 50, 6, 4)
    assert minibatch_cka([(x, y)]) == pytest.approx(linear_cka(x, y, debiased=True), abs=1e-10)
    acc = MinibatchCKA()
    batches = [(x[i:i + 10], y[i:i + 10]) for i in range(0, 50, 10)]
    for b in batches:
        acc.update(*b)
    assert acc.value() == pytest.approx(minibatch_cka(batches), abs=1e-12)
    # the minibatch estimate converges to the full-data CKA: close for a strongly related pair
    assert acc.value() == pytest.approx(linear_cka(x, y), abs=0.15)
    assert minibatch_cka([(x[i:i + 10], x[i:i + 10]) for i in range(0, 50, 10)]) == pytest.approx(1.0)


@FAST
@given(st.integers(0, 10_000), st.integers(2, 8))
def test_domain_cka_one_distribution_vs_shifted(seed, p):
    rng = np.random.default_rng(seed)
    mix = rng.normal(size=(p, p))
    a, b = rng.normal(size=(4000, p)) @ mix, rng.normal(size=(4000, p)) @ mix
    same = domain_cka(a, b)
    assert same > 0.97
    # another covariance structure (variance moved to other directions) is clearly lower
    profile = np.geomspace(4, 0.25, p)
    ref = rng.normal(size=(4000, p)) * profile
    shifted = rng.normal(size=(4000, p)) * profile[::-1]
    assert domain_cka(ref, shifted) < domain_cka(ref, rng.normal(size=(4000, p)) * profile) - 0.3
    q = ortho_group.rvs(p, random_state=seed)
    # orthogonal transform and isotropic scaling applied to both sets leave it unchanged
    assert domain_cka(3 * a @ q, 0.5 * b @ q) == pytest.approx(same, abs=1e-9)
    assert domain_cka(a, b) == pytest.approx(domain_cka(b, a), abs=1e-12)


def test_mean_shift_term_sees_a_mean_shift_that_domain_cka_ignores():
    rng = np.random.default_rng(5)
    a, b = rng.normal(size=(3000, 4)), rng.normal(size=(3000, 4))
    assert mean_shift(a, b) < 0.01
    assert domain_cka(a, b + 3.0) == pytest.approx(domain_cka(a, b), abs=1e-9)
    assert mean_shift(a, b + 3.0) == pytest.approx(4 * 9 / 8, rel=0.1)  # ‖3·1‖² / (4 + 4)


def test_streaming_domain_equals_batch_and_validation():
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(300, 5)) + 100, rng.normal(size=(200, 5)) * 2
    acc_a, acc_b = CovarianceAccumulator(5), CovarianceAccumulator(5)
    for part in np.array_split(a, 7):
        acc_a.update(part)
    acc_b.update(b)
    from backend.analysis.cka import domain_cka_from

    assert domain_cka_from(acc_a, acc_b)[0] == pytest.approx(domain_cka(a, b), abs=1e-10)
    with pytest.raises(ValueError, match="same n rows"):
        linear_cka(a[:10], b[:9])
    with pytest.raises(ValueError, match="n >= 4"):
        linear_cka(a[:3], a[:3] * 2, debiased=True)
    assert np.isnan(linear_cka(np.ones((10, 3)), a[:10]))  # zero variance: undefined

"""Significance over seeds (scipy / statsmodels): paired t-test, 95 % confidence intervals, Holm–Bonferroni;
and a frame-level bootstrap interval for an mIoU pooled over the instances of a set of frames.

Methods are compared on the same seeds (and domains), so tests are paired: the i-th value of `a` and of `b`
come from the same seed.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy import stats
from statsmodels.stats.multitest import multipletests

N_RESAMPLES = 10_000  # bootstrap resamples: a p value resolves to 2 / 10,001 (2,000 floored it at 0.001)

__all__ = ["N_RESAMPLES", "MeanCI", "PairedTest", "BootstrapDiff", "mean_ci", "frame_bootstrap_ci", "paired_frame_bootstrap",
           "paired_ttest", "holm", "holm_family", "compare_to_reference", "paired_effect_size", "min_detectable_effect", "TrendTest",
           "linear_trend_test"]


@dataclass(frozen=True)
class MeanCI:
    """Mean of n values with a two-sided t confidence interval [low, high] at `level`, and the sample std."""

    mean: float
    low: float
    high: float
    std: float
    n: int
    level: float

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class PairedTest:
    """Paired t-test of a - b: mean difference with its CI, t, two-sided p, Holm-adjusted p (when set)."""

    name: str
    diff: MeanCI
    t: float
    p: float
    p_holm: float | None = None
    significant: bool | None = None

    def to_dict(self) -> dict:
        d = asdict(self)
        d["diff"] = self.diff.to_dict()
        return d


def mean_ci(values, *, level: float = 0.95) -> MeanCI:
    """Mean and t-interval of a 1-D sample (n = 1: the interval is the point; std 0)."""
    x = np.asarray(values, np.float64).ravel()
    if x.size == 0:
        raise ValueError("mean_ci: no values")
    m = float(x.mean())
    if x.size == 1:
        return MeanCI(m, m, m, 0.0, 1, level)
    sd = float(x.std(ddof=1))
    half = float(stats.t.ppf(0.5 + level / 2, x.size - 1) * sd / np.sqrt(x.size))
    return MeanCI(m, m - half, m + half, sd, int(x.size), level)


def frame_bootstrap_ci(values, frames, *, level: float = 0.95, n_resamples: int = N_RESAMPLES,
                       seed: int = 0) -> MeanCI:
    """Mean over instances with a percentile bootstrap interval that resamples whole frames.

    Instances of one frame share its scene and are not independent, so the frames are the resampling unit
    (a cluster bootstrap): each resample draws len(unique frames) frames with replacement and pools their
    instances. `values` float[N] (e.g. per-instance IoU), `frames` int[N] (the frame each belongs to).
    `std` is the bootstrap standard error; `n` the number of frames.
    """
    x = np.asarray(values, np.float64).ravel()
    g = np.asarray(frames).ravel()
    if x.size == 0 or x.size != g.size:
        raise ValueError(f"frame_bootstrap_ci: {x.size} values and {g.size} frame labels; need equal, non-zero counts")
    _, inv = np.unique(g, return_inverse=True)
    sums, counts = np.bincount(inv, weights=x), np.bincount(inv).astype(np.float64)
    m = float(x.mean())
    if sums.size == 1:
        return MeanCI(m, m, m, 0.0, 1, level)

    def pooled(idx, axis=-1):  # idx: frame indices of one (or a batch of) resample(s)
        idx = np.asarray(idx, np.intp)
        return sums[idx].sum(axis) / counts[idx].sum(axis)

    res = stats.bootstrap((np.arange(sums.size),), pooled, n_resamples=n_resamples, confidence_level=level,
                          method="percentile", vectorized=True, rng=np.random.default_rng(seed))
    lo, hi = res.confidence_interval
    return MeanCI(m, float(lo), float(hi), float(res.standard_error), int(sums.size), level)


@dataclass(frozen=True)
class BootstrapDiff:
    """A paired frame-bootstrap difference: the mean difference with its percentile interval, bootstrap standard
    error, two-sided bootstrap p (twice the smaller tail share beyond 0, as (k + 1) / (n + 1) so it is never 0)
    and the frames resampled."""

    mean: float
    low: float
    high: float
    se: float
    p: float
    n_frames: int
    level: float

    def to_dict(self) -> dict:
        return asdict(self)


def paired_frame_bootstrap(domains, *, level: float = 0.95, n_resamples: int = N_RESAMPLES, seed: int = 0) -> BootstrapDiff:
    """Bootstrap interval of a paired difference pooled per domain and averaged over domains, resampling frames.

    Two methods evaluated on the same frames give per-instance differences d (method a - method b, e.g. each
    averaged over seeds first). Per domain the statistic is the instance-pooled mean of d; over domains, their
    plain mean (as the tables average per-domain mIoU). Each resample draws, independently per domain, that
    domain's frames with replacement (a stratified cluster bootstrap: instances of one frame stay together).

    Args:
        domains: a sequence of (d float[N], frames int[N]) pairs, one per domain.
    """
    parts = []
    for d, g in domains:
        x, f = np.asarray(d, np.float64).ravel(), np.asarray(g).ravel()
        if x.size == 0 or x.size != f.size:
            raise ValueError(f"paired_frame_bootstrap: {x.size} differences and {f.size} frame labels in a domain; "
                             "need equal, non-zero counts")
        _, inv = np.unique(f, return_inverse=True)
        parts.append((np.bincount(inv, weights=x), np.bincount(inv).astype(np.float64)))
    if not parts:
        raise ValueError("paired_frame_bootstrap: no domains")
    point = float(np.mean([s.sum() / c.sum() for s, c in parts]))
    rng = np.random.default_rng(seed)
    boot = np.zeros(n_resamples)
    for s, c in parts:
        idx = rng.integers(0, s.size, size=(n_resamples, s.size))
        boot += s[idx].sum(1) / c[idx].sum(1)
    boot /= len(parts)
    lo, hi = np.quantile(boot, [(1 - level) / 2, (1 + level) / 2])
    tail = min(int(np.sum(boot <= 0)), int(np.sum(boot >= 0)))
    p = float(min(1.0, 2 * (tail + 1) / (n_resamples + 1)))  # never 0: at most 1 / n_resamples resolution
    return BootstrapDiff(point, float(lo), float(hi), float(boot.std(ddof=1)), p,
                         int(sum(s.size for s, _ in parts)), level)


def paired_ttest(a, b, *, name: str = "", level: float = 0.95) -> PairedTest:
    """Paired two-sided t-test of `a` vs `b` (same length >= 2, paired by position, e.g. by seed).

    Only an exactly constant difference is untestable by the t statistic: a == b everywhere gives t = 0, p = 1; a
    constant non-zero difference gives t = ±inf, p = 0. Differences that merely look constant (e.g. ~1e-9 apart, the
    float noise of two near-identical runs) are tested as they are, by scipy.
    """
    a, b = np.asarray(a, np.float64).ravel(), np.asarray(b, np.float64).ravel()
    if a.shape != b.shape:
        raise ValueError(f"paired_ttest: samples differ in length ({a.size} vs {b.size}); pair them by seed")
    if a.size < 2:
        raise ValueError("paired_ttest needs at least 2 paired values (seeds)")
    d = a - b
    ci = mean_ci(d, level=level)
    if np.all(d == d[0]):  # exact: np.allclose's atol 1e-8 turned ~1e-9 noise into t = ±inf, p = 0
        t, p = (0.0, 1.0) if d[0] == 0 else (float(np.sign(d[0]) * np.inf), 0.0)
    else:
        res = stats.ttest_rel(a, b)
        t, p = float(res.statistic), float(res.pvalue)
    return PairedTest(name, ci, t, p)


def holm(pvalues, *, alpha: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Holm–Bonferroni over a family of p-values: (reject bool[n], adjusted p float[n])."""
    p = np.asarray(pvalues, np.float64).ravel()
    if p.size == 0:
        return np.zeros(0, bool), np.zeros(0)
    reject, p_adj, _, _ = multipletests(p, alpha=alpha, method="holm")
    return reject, p_adj


def holm_family(records: list[dict], *, alpha: float = 0.05) -> None:
    """Holm over a family of test records in place: each record's "p" gives its "p_holm" and "significant"; then,
    as their own family, the records' "bootstrap" dicts (where present) get theirs from the bootstrap "p"."""
    for recs, get in ((records, lambda r: r), ([r for r in records if r.get("bootstrap")], lambda r: r["bootstrap"])):
        if recs:
            reject, p_adj = holm([get(r)["p"] for r in recs], alpha=alpha)
            for r, rej, pa in zip(recs, reject, p_adj):
                get(r)["p_holm"], get(r)["significant"] = float(pa), bool(rej)


def compare_to_reference(scores: dict[str, list[float]], reference: str, *, alpha: float = 0.05,
                         level: float = 0.95) -> list[PairedTest]:
    """Paired tests of `reference` against every other method (values paired by position), Holm-corrected as
    one family. Returns one PairedTest per other method, named "<reference> vs <method>" (diff = ref - other)."""
    if reference not in scores:
        raise ValueError(f"compare_to_reference: reference {reference!r} not among {sorted(scores)}")
    tests = [paired_ttest(scores[reference], v, name=f"{reference} vs {k}", level=level)
             for k, v in scores.items() if k != reference]
    reject, p_adj = holm([t.p for t in tests], alpha=alpha)
    return [PairedTest(t.name, t.diff, t.t, t.p, float(pa), bool(r)) for t, pa, r in zip(tests, p_adj, reject)]


def paired_effect_size(a, b) -> float | None:
    """d_z of a paired comparison: mean / sd of the differences a - b (ddof 1); None when n < 2 or the sd is 0."""
    d = np.asarray(a, np.float64).ravel() - np.asarray(b, np.float64).ravel()
    if d.size < 2:
        return None
    sd = float(d.std(ddof=1))
    return None if sd == 0 else float(d.mean() / sd)


def min_detectable_effect(sd: float, n: int, *, alpha: float = 0.05, power: float = 0.8) -> float | None:
    """The true mean difference a two-sided paired t-test at `alpha` detects with probability `power`, given the sd of
    the paired differences and n pairs: (t_{1-alpha/2, n-1} + t_{power, n-1}) * sd / sqrt(n) (the usual
    normal-approximation bound with t quantiles). None when n < 2. Same units as `sd`."""
    if n < 2 or not np.isfinite(sd):
        return None
    df = n - 1
    return float((stats.t.ppf(1 - alpha / 2, df) + stats.t.ppf(power, df)) * sd / np.sqrt(n))


@dataclass(frozen=True)
class TrendTest:
    """A pre-specified linear trend over a dose (e.g. the edge-loss weight): per replicate (seed) the least-squares
    slope of the outcome on `x`, and a two-sided one-sample t-test of the slopes against 0."""

    x: tuple[float, ...]
    slope: MeanCI
    t: float
    p: float
    slopes: tuple[float, ...]

    def to_dict(self) -> dict:
        d = asdict(self)
        d["slope"] = self.slope.to_dict()
        return d


def linear_trend_test(x, y, *, level: float = 0.95) -> TrendTest:
    """Linear contrast over doses `x` float[K] for outcomes `y` float[n, K] (row = one seed, column = one dose).

    The contrast weights are the centred doses, so the per-seed statistic is the least-squares slope
    Σ (x_k - x̄) y_k / Σ (x_k - x̄)²; the slopes are tested against 0 with a one-sample t-test (n >= 2).
    """
    xv = np.asarray(x, np.float64).ravel()
    yv = np.asarray(y, np.float64)
    if yv.ndim != 2 or yv.shape[1] != xv.size or xv.size < 2:
        raise ValueError(f"linear_trend_test: y must be [n seeds, {xv.size} doses], got {yv.shape}")
    if yv.shape[0] < 2:
        raise ValueError("linear_trend_test needs at least 2 replicates (seeds)")
    w = xv - xv.mean()
    if not np.any(w):
        raise ValueError("linear_trend_test: the doses are all equal")
    slopes = yv @ w / float(w @ w)
    ci = mean_ci(slopes, level=level)
    if np.all(slopes == slopes[0]):
        t, p = (0.0, 1.0) if slopes[0] == 0 else (float(np.sign(slopes[0]) * np.inf), 0.0)
    else:
        res = stats.ttest_1samp(slopes, 0.0)
        t, p = float(res.statistic), float(res.pvalue)
    return TrendTest(tuple(float(v) for v in xv), ci, t, p, tuple(float(s) for s in slopes))

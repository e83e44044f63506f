"""Label-free failure signals of one predicted mask, and how well a signal ranks failures (pure numpy / scipy).

Per predicted mask, without ground truth:
- `predicted_iou`: SAM's IoU head (taken from the prediction; nothing to compute here);
- `stability`: IoU of the mask binarised at logit +offset with the one at -offset (Meta's AMG stability score);
- `jitter`: mean IoU with the original mask of the masks the same model gives at k nearby interior points of it
  (seeded; `jitter_points` picks them, the caller's `segment` decodes them);
- `depth_boundary`: the fraction of the mask's boundary pixels (with valid depth) lying on a depth discontinuity;
- `depth_spread`: the median absolute deviation of the valid depth inside the mask (metres);
- `disagreement`: 1 - IoU between two compared models' masks for the same prompt.

Every signal is oriented by `HIGHER_IS_BETTER`; `confidence` turns a value into "higher = more likely right", the
orientation `spearman_rho` and `precision_at_worst` assume. A value of NaN means "not available" (no valid depth,
one model only).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from scipy import ndimage, stats

from backend.errors import PromptError

__all__ = ["SIGNALS", "HIGHER_IS_BETTER", "stability", "mask_iou", "jitter_points", "jitter_agreement",
           "depth_discontinuities", "depth_boundary_agreement", "depth_spread", "disagreement", "confidence",
           "spearman_rho", "precision_at_worst", "bootstrap_ci"]

SIGNALS = ("predicted_iou", "stability", "jitter", "depth_boundary", "depth_spread", "disagreement")
HIGHER_IS_BETTER = {"predicted_iou": True, "stability": True, "jitter": True, "depth_boundary": True,
                    "depth_spread": False, "disagreement": False}


def stability(logits: np.ndarray, *, offset: float = 1.0, threshold: float = 0.0) -> float:
    """Meta's stability score of one mask: |logits > threshold + offset| / |logits > threshold - offset|.

    Args:
        logits: float[H, W] mask logits (at the frame's resolution, as Meta's AMG scores them).
    Returns 1.0 for a mask empty at both thresholds (nothing there to be unstable)."""
    lg = np.asarray(logits, np.float64)
    union = int((lg > threshold - offset).sum())
    return 1.0 if union == 0 else float((lg > threshold + offset).sum()) / union


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two bool[H, W] masks (1.0 when both are empty)."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    if a.shape != b.shape:
        raise PromptError(f"mask_iou: masks differ in shape {a.shape} vs {b.shape}")
    union = int((a | b).sum())
    return 1.0 if union == 0 else float((a & b).sum()) / union


def jitter_points(mask: np.ndarray, point: np.ndarray, *, k: int = 4, seed: int = 0, radius_frac: float = 0.25,
                  margin_px: float = 2.0) -> np.ndarray:
    """k interior points of `mask` near `point`, drawn without replacement by a seeded generator.

    Candidates are mask pixels at least `margin_px` from the mask's boundary and within `radius_frac` *
    sqrt(area) (at least 3 px) of `point`; when none qualify, any mask pixel within that radius, then any mask
    pixel at all. Fewer than k candidates: all of them.

    Args:
        mask: bool[H, W] the predicted mask; point: float[2] (x, y) pixels, the original prompt.
    Returns:
        float[n, 2] (x, y) pixels, n = min(k, candidates); float[0, 2] for an empty mask.
    """
    if k < 1:
        raise PromptError(f"jitter_points: k must be >= 1, got {k}")
    m = np.asarray(mask, bool)
    if not m.any():
        return np.zeros((0, 2), np.float64)
    ys, xs = np.nonzero(m)
    radius = max(3.0, radius_frac * np.sqrt(len(xs)))
    near = (xs - point[0]) ** 2 + (ys - point[1]) ** 2 <= radius ** 2
    deep = ndimage.distance_transform_edt(np.pad(m, 1))[1:-1, 1:-1][ys, xs] >= margin_px
    for pick in (near & deep, near, np.ones_like(near)):
        if pick.any():
            break
    idx = np.flatnonzero(pick)
    rng = np.random.default_rng(seed)
    chosen = rng.choice(idx, size=min(k, len(idx)), replace=False)
    return np.stack([xs[chosen], ys[chosen]], axis=1).astype(np.float64)


def jitter_agreement(segment: Callable[[np.ndarray], np.ndarray], mask: np.ndarray, point: np.ndarray, *,
                     k: int = 4, seed: int = 0) -> float:
    """Mean IoU between `mask` and the masks `segment` gives at `jitter_points(mask, point)`.

    Args:
        segment: maps a point float[2] (x, y) pixels to the model's mask bool[H, W] for that prompt.
        mask: bool[H, W] the original mask; point: float[2] (x, y) its prompt.
    Returns 0.0 for an empty mask (a prediction with nothing in it agrees with nothing)."""
    pts = jitter_points(mask, np.asarray(point, np.float64), k=k, seed=seed)
    if len(pts) == 0:
        return 0.0
    return float(np.mean([mask_iou(segment(p), mask) for p in pts]))


def depth_discontinuities(depth: np.ndarray, *, abs_m: float = 0.01, rel: float = 0.02) -> np.ndarray:
    """bool[H, W]: pixels whose depth differs from a 4-neighbour's by more than max(abs_m, rel * depth).

    Args:
        depth: float[H, W] metres, 0 (or non-finite) = missing; pairs with a missing pixel never count."""
    d = np.nan_to_num(np.asarray(depth, np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    valid = d > 0
    out = np.zeros(d.shape, bool)
    for axis in (0, 1):
        a = d.take(range(d.shape[axis] - 1), axis=axis)
        b = d.take(range(1, d.shape[axis]), axis=axis)
        ok = valid.take(range(d.shape[axis] - 1), axis=axis) & valid.take(range(1, d.shape[axis]), axis=axis)
        jump = ok & (np.abs(a - b) > np.maximum(abs_m, rel * np.minimum(a, b)))
        pad_lo = [(0, 0), (0, 0)]
        pad_hi = [(0, 0), (0, 0)]
        pad_lo[axis], pad_hi[axis] = (0, 1), (1, 0)
        out |= np.pad(jump, pad_lo) | np.pad(jump, pad_hi)  # both pixels of a jumping pair
    return out


def _boundary(mask: np.ndarray) -> np.ndarray:
    """Mask pixels with a 4-neighbour outside the mask (the image border is not a boundary)."""
    inner = ndimage.binary_erosion(mask, structure=ndimage.generate_binary_structure(2, 1), border_value=1)
    return mask & ~inner


def depth_boundary_agreement(mask: np.ndarray, depth: np.ndarray, *, tol_px: int = 1, abs_m: float = 0.01,
                             rel: float = 0.02) -> float:
    """Fraction of the mask's boundary pixels that lie within `tol_px` of a depth discontinuity.

    Boundary pixels without valid depth, or whose whole `tol_px` neighbourhood lacks valid depth, are ignored
    (a transparent object's missing depth says nothing either way).

    Args:
        mask: bool[H, W]; depth: float[H, W] metres, 0 = missing.
    Returns:
        A value in [0, 1]; NaN when no boundary pixel has valid depth (or the mask is empty)."""
    m = np.asarray(mask, bool)
    d = np.nan_to_num(np.asarray(depth, np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    if m.shape != d.shape:
        raise PromptError(f"depth_boundary_agreement: mask {m.shape} and depth {d.shape} differ in shape")
    edge = _boundary(m) & (d > 0)
    if not edge.any():
        return float("nan")
    disc = depth_discontinuities(d, abs_m=abs_m, rel=rel)
    if tol_px > 0:
        disc = ndimage.binary_dilation(disc, structure=np.ones((2 * tol_px + 1,) * 2, bool))
    return float(disc[edge].mean())


def depth_spread(mask: np.ndarray, depth: np.ndarray) -> float:
    """Median absolute deviation (metres) of the valid depth inside `mask`; NaN when none of it is valid.

    Args:
        mask: bool[H, W]; depth: float[H, W] metres, 0 = missing."""
    m = np.asarray(mask, bool)
    d = np.asarray(depth, np.float64)
    if m.shape != d.shape:
        raise PromptError(f"depth_spread: mask {m.shape} and depth {d.shape} differ in shape")
    v = d[m]
    v = v[np.isfinite(v) & (v > 0)]
    if v.size == 0:
        return float("nan")
    return float(np.median(np.abs(v - np.median(v))))


def disagreement(a: np.ndarray, b: np.ndarray) -> float:
    """1 - IoU of two models' bool[H, W] masks for the same prompt."""
    return 1.0 - mask_iou(a, b)


def confidence(name: str, values: Any) -> np.ndarray:
    """float[N] oriented so that higher = more likely right (a "lower is better" signal negated)."""
    if name not in HIGHER_IS_BETTER:
        raise PromptError(f"unknown signal {name!r}; signals: {', '.join(HIGHER_IS_BETTER)}")
    v = np.asarray(values, np.float64)
    return v if HIGHER_IS_BETTER[name] else -v


def spearman_rho(conf: np.ndarray, iou: np.ndarray) -> float:
    """Spearman's rho of a confidence with the true IoU over the instances where both are finite (NaN if < 3,
    or when either is constant)."""
    c, y = np.asarray(conf, np.float64), np.asarray(iou, np.float64)
    ok = np.isfinite(c) & np.isfinite(y)
    if ok.sum() < 3 or np.ptp(c[ok]) == 0 or np.ptp(y[ok]) == 0:
        return float("nan")
    # Pearson's r of the average ranks: scipy's spearmanr without its per-call overhead (the bootstrap calls it a lot)
    rc, ry = stats.rankdata(c[ok]), stats.rankdata(y[ok])
    rc -= rc.mean()
    ry -= ry.mean()
    return float(rc @ ry / np.sqrt((rc @ rc) * (ry @ ry)))


def precision_at_worst(conf: np.ndarray, iou: np.ndarray, *, fraction: float = 0.1) -> float:
    """Precision@k of finding the worst `fraction` of instances: of the k = ceil(fraction * N) instances the
    signal calls least confident, the share that are among the k of lowest true IoU.

    A missing confidence (NaN) ranks as neither (it sits in the middle: the median of the others). Ties in the
    true IoU at the k-th value count every tied instance as worst; ties of the signal are broken by index.
    Chance level is about `fraction`."""
    if not 0 < fraction < 1:
        raise PromptError(f"precision_at_worst: fraction must be in (0, 1), got {fraction}")
    c, y = np.asarray(conf, np.float64).copy(), np.asarray(iou, np.float64)
    n = len(y)
    if n == 0:
        return float("nan")
    bad = ~np.isfinite(c)
    if bad.all():
        return float("nan")
    c[bad] = np.median(c[~bad])
    k = max(1, int(np.ceil(fraction * n)))
    flagged = np.argsort(c, kind="stable")[:k]
    kth = np.sort(y)[k - 1]
    return float((y[flagged] <= kth).mean())


def bootstrap_ci(fn: Callable[..., float], *arrays: np.ndarray, n_boot: int = 500, seed: int = 0,
                 level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap CI of `fn(*arrays)` resampling instances (rows) with replacement, seeded.

    Resamples where `fn` is NaN are dropped; (NaN, NaN) when all are."""
    arrs = [np.asarray(a) for a in arrays]
    n = len(arrs[0])
    if n == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    vals = []
    for _ in range(n_boot):
        idx = rng.integers(0, n, n)
        vals.append(fn(*(a[idx] for a in arrs)))
    v = np.asarray(vals, np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan"), float("nan")
    lo = (1 - level) / 2
    return float(np.quantile(v, lo)), float(np.quantile(v, 1 - lo))

"""The same-domain floor of the domain CKA, and the test that calls a block "shifted" (pure maths, no IO).

Two disjoint halves of ONE source set, of the same sizes as the source-vs-target comparison, give
rho_floor: what the domain CKA reads when there is no domain shift at all (finite samples never give 1). A block's
shift beyond the floor is

    shift_l = (1 - rho_l) - (1 - rho_floor_l) = rho_floor_l - rho_l        (> 0: the target really differs)

per seed (image subset). It is called real when a one-sided paired t-test over the seeds rejects shift <= 0 at
level `alpha` after Holm's step-down correction across the blocks of the report (one family per report).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats
from statsmodels.stats.multitest import multipletests

__all__ = ["FLOOR_TEST", "ShiftTest", "shift_test"]

FLOOR_TEST = ("shift_l = rho_floor_l - rho_l per seed (rho_floor: source vs a disjoint half of the source, same sizes "
              "and seeds); shifted when the one-sided paired t-test over seeds rejects shift <= 0 at alpha={alpha} "
              "after Holm across the {n} blocks")


@dataclass(frozen=True)
class ShiftTest:
    """Per block: the mean shift beyond the floor over seeds, its std, the raw and the Holm-adjusted p-value.

    `shifted` is None when the test cannot be made (fewer than 2 seeds, or a nan value).
    """

    shift: tuple[float, ...]
    shift_std: tuple[float, ...]
    p_value: tuple[float | None, ...]
    p_holm: tuple[float | None, ...]
    shifted: tuple[bool | None, ...]
    alpha: float
    description: str


def _one_sided_p(d: np.ndarray) -> float:
    """p of H0: mean(d) <= 0 against mean(d) > 0, a one-sample t-test over the seeds."""
    if float(np.std(d)) == 0.0:  # every seed saw the same shift: certain when it is positive, never when not
        return 0.0 if float(np.mean(d)) > 0 else 1.0
    return float(stats.ttest_1samp(d, 0.0, alternative="greater").pvalue)


def shift_test(rho: np.ndarray, rho_floor: np.ndarray, *, alpha: float = 0.05) -> ShiftTest:
    """Which blocks differ from the same-domain floor.

    Args:
        rho: float[L, R] domain CKA per block and seed (source vs target).
        rho_floor: float[L, R] the same-domain floor per block and seed (source vs source, same seeds).
        alpha: family-wise error rate over the L blocks (Holm).

    Returns:
        A `ShiftTest`: per block mean and std of shift = rho_floor - rho, p-values, and whether it is real.
    """
    rho, floor = np.asarray(rho, dtype=np.float64), np.asarray(rho_floor, dtype=np.float64)
    if rho.shape != floor.shape or rho.ndim != 2:
        raise ValueError(f"rho and rho_floor must both be [blocks, seeds], got {rho.shape} and {floor.shape}")
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must be in (0, 1), got {alpha}")
    d = floor - rho
    n_layers, n_seeds = d.shape
    means = tuple(float(np.mean(row)) for row in d)
    stds = tuple(float(np.std(row, ddof=1)) if n_seeds > 1 else 0.0 for row in d)
    testable = [i for i in range(n_layers) if n_seeds >= 2 and np.all(np.isfinite(d[i]))]
    raw: list[float | None] = [None] * n_layers
    adj: list[float | None] = [None] * n_layers
    for i in testable:
        raw[i] = _one_sided_p(d[i])
    if testable:
        _, p_adj, _, _ = multipletests([raw[i] for i in testable], alpha=alpha, method="holm")
        for i, q in zip(testable, p_adj):
            adj[i] = float(q)
    shifted = tuple(None if q is None else bool(q < alpha) for q in adj)
    return ShiftTest(shift=means, shift_std=stds, p_value=tuple(raw), p_holm=tuple(adj), shifted=shifted,
                     alpha=alpha, description=FLOOR_TEST.format(alpha=alpha, n=len(testable)))

"""A combination of label-free signals: an L2-regularised logistic regression of "this mask is among the worst",
fitted on some domains and evaluated on the others (leave-one-domain-out), so no domain's labels train its score.

scikit-learn is not a dependency of the project; the model is small (a few features), so it is fitted here by
scipy's L-BFGS on the exact penalised log-loss. Features are standardised by the training rows' mean and
standard deviation; a missing value (NaN: no valid depth) is imputed at the training mean (0 after
standardising), so a frame without depth falls back on the other signals.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy import optimize

from backend.errors import ConfigError

__all__ = ["Combination", "fit_combination", "worst_labels", "leave_one_domain_out", "COMBINED_FEATURES"]

# every signal a single model gives (model disagreement needs a second model, so the studio cannot always have it)
COMBINED_FEATURES = ("predicted_iou", "stability", "jitter", "depth_boundary", "depth_spread")


@dataclass(frozen=True)
class Combination:
    """A fitted logistic combination: P(wrong) = sigmoid(intercept + coef . (x - mean) / std).

    Args:
        features: signal names, in the order of `coef`.
        mean, std: the training rows' per-feature mean and standard deviation (std 1 where constant).
        coef: weights of the standardised features; intercept: the bias.
        l2: the penalty it was fitted with; bad_fraction: the share of each training domain labelled "wrong".
        trained_on: the domains whose rows fitted it.
    """

    features: tuple[str, ...]
    mean: tuple[float, ...]
    std: tuple[float, ...]
    coef: tuple[float, ...]
    intercept: float
    l2: float = 1.0
    bad_fraction: float = 0.25
    trained_on: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        n = len(self.features)
        if not n or any(len(getattr(self, f)) != n for f in ("mean", "std", "coef")):
            raise ConfigError("Combination: features, mean, std and coef must be non-empty and of one length")
        if any(s <= 0 for s in self.std):
            raise ConfigError("Combination.std must be > 0 for every feature")

    def p_wrong(self, x: np.ndarray) -> np.ndarray:
        """float[N] probability that each mask is among the worst, from float[N, F] features (NaN = missing)."""
        z = (np.asarray(x, np.float64) - np.asarray(self.mean)) / np.asarray(self.std)
        z = np.where(np.isfinite(z), z, 0.0)
        return 1.0 / (1.0 + np.exp(-(z @ np.asarray(self.coef) + self.intercept)))

    def confidence(self, x: np.ndarray) -> np.ndarray:
        """float[N], higher = more likely right (1 - P(wrong)), the orientation of the other signals."""
        return 1.0 - self.p_wrong(x)

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Combination":
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ConfigError(f"unknown Combination fields {sorted(unknown)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def worst_labels(iou: np.ndarray, domains: Sequence[str], *, fraction: float = 0.25) -> np.ndarray:
    """int[N] 1 for the rows whose IoU is in the lowest `fraction` of their own domain (ties included)."""
    y = np.asarray(iou, np.float64)
    dom = np.asarray(domains)
    out = np.zeros(len(y), np.int64)
    for d in np.unique(dom):
        sel = dom == d
        out[sel] = y[sel] <= np.quantile(y[sel], fraction)
    return out


def fit_combination(x: np.ndarray, y: np.ndarray, *, features: Sequence[str] = COMBINED_FEATURES, l2: float = 1.0,
                    bad_fraction: float = 0.25, trained_on: Sequence[str] = ()) -> Combination:
    """Fit P(y = 1 | x) by L2-penalised logistic regression (L-BFGS on the exact loss; the bias unpenalised).

    Args:
        x: float[N, F] features (NaN = missing, imputed at the mean); y: int[N] 1 = wrong, 0 = right.
    """
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    if x.ndim != 2 or x.shape[1] != len(features) or len(y) != len(x):
        raise ConfigError(f"fit_combination: x must be [N, {len(features)}] and y [N], got {x.shape} and {y.shape}")
    if len(np.unique(y)) < 2:
        raise ConfigError("fit_combination: the training rows need both wrong and right masks")
    mean = np.array([np.nanmean(c) if np.isfinite(c).any() else 0.0 for c in x.T])
    std = np.array([np.nanstd(c) if np.isfinite(c).sum() > 1 else 1.0 for c in x.T])
    std = np.where(std > 1e-12, std, 1.0)
    z = (x - mean) / std
    z = np.where(np.isfinite(z), z, 0.0)
    n = len(y)

    def loss(w: np.ndarray) -> tuple[float, np.ndarray]:
        s = z @ w[1:] + w[0]
        # log(1 + e^s) - y s, computed stably
        val = np.logaddexp(0.0, s) - y * s
        p = 1.0 / (1.0 + np.exp(-s))
        g = p - y
        grad = np.concatenate([[g.sum()], z.T @ g + l2 * w[1:]]) / n
        return float(val.sum() + 0.5 * l2 * w[1:] @ w[1:]) / n, grad

    res = optimize.minimize(loss, np.zeros(z.shape[1] + 1), jac=True, method="L-BFGS-B")
    w = res.x
    return Combination(tuple(features), tuple(float(v) for v in mean), tuple(float(v) for v in std),
                       tuple(float(v) for v in w[1:]), float(w[0]), float(l2), float(bad_fraction),
                       tuple(trained_on))


def leave_one_domain_out(x: np.ndarray, iou: np.ndarray, domains: Sequence[str], *,
                         features: Sequence[str] = COMBINED_FEATURES, l2: float = 1.0, bad_fraction: float = 0.25
                         ) -> dict[str, tuple[Combination, np.ndarray]]:
    """For every domain: the combination fitted on the OTHER domains' rows and its confidence on this domain's.

    Args:
        x: float[N, F] features; iou: float[N] true IoU (only the training rows' labels are read by each fit);
        domains: the domain of each row.
    Returns:
        {held-out domain: (its combination, confidence float[n_domain] on its rows in row order)}.
    """
    dom = np.asarray(domains)
    x = np.asarray(x, np.float64)
    y = np.asarray(iou, np.float64)
    out = {}
    names = list(dict.fromkeys(dom.tolist()))
    if len(names) < 2:
        raise ConfigError("leave_one_domain_out needs rows of at least two domains")
    for d in names:
        train = dom != d
        labels = worst_labels(y[train], dom[train], fraction=bad_fraction)
        combo = fit_combination(x[train], labels, features=features, l2=l2, bad_fraction=bad_fraction,
                                trained_on=tuple(n for n in names if n != d))
        out[d] = (combo, combo.confidence(x[dom == d]))
    return out

"""Linear CKA and the domain-similarity measures of docs/design.md, as pure maths: arrays in, numbers out.

Numpy or torch at the boundary, torch float64 inside. No IO, no hooks, no seeding here.

- `linear_cka(x, y)`: Kornblith et al. 2019 linear CKA between two representations of the SAME n inputs, in
  its Gram form (`cka_gram`) and feature-space form (`cka_features`), biased or debiased (U-statistic HSIC).
- `minibatch_cka(pairs)`: the minibatch estimator of Nguyen et al. 2021 (unbiased HSIC averaged over batches).
- `domain_cka(x_source, x_target)`: for UNPAIRED token sets of one feature space,
  rho = <S_s, S_t>_F / (||S_s||_F ||S_t||_F) with S the centred covariance of each set, and `mean_shift`.
- `CovarianceAccumulator` / `PairedAccumulator`: streaming float64 moments that give exactly the batch answers,
  for R replicates at once (one per seed subset): each update adds per-image moments with weights [R, B].

A measure that is undefined (a representation with zero variance) returns nan.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np
import torch

__all__ = [
    "gram_linear", "center_gram", "cka_gram", "cka_features", "linear_cka", "hsic_unbiased", "minibatch_cka",
    "MinibatchCKA", "CovarianceAccumulator", "PairedAccumulator", "domain_cka", "mean_shift",
    "domain_cka_from", "mean_shift_from",
]

ArrayLike = np.ndarray | torch.Tensor
_F64 = torch.float64


def _t(a: ArrayLike, *, ndim: int | tuple[int, ...] = 2, name: str = "x") -> torch.Tensor:
    t = torch.as_tensor(a).detach().to(_F64)
    allowed = (ndim,) if isinstance(ndim, int) else ndim
    if t.ndim not in allowed:
        raise ValueError(f"{name} must have {' or '.join(map(str, allowed))} dimensions, got shape {tuple(t.shape)}")
    return t


def _paired(x: ArrayLike, y: ArrayLike) -> tuple[torch.Tensor, torch.Tensor]:
    xt, yt = _t(x, name="x"), _t(y, name="y")
    if xt.shape[0] != yt.shape[0]:
        raise ValueError(f"paired CKA needs the same n rows in x and y, got {xt.shape[0]} and {yt.shape[0]}")
    return xt, yt


def _ratio(num: torch.Tensor | float, den: torch.Tensor | float) -> float:
    num, den = float(num), float(den)
    return num / den if den > 0 and math.isfinite(den) else float("nan")


# -- Gram form ------------------------------------------------------------------------------------------------
def gram_linear(x: ArrayLike) -> torch.Tensor:
    """The linear kernel Gram matrix K = X Xᵀ. x: [n, p] -> float64 [n, n]."""
    xt = _t(x)
    return xt @ xt.T


def center_gram(gram: ArrayLike, *, unbiased: bool = False) -> torch.Tensor:
    """Centre a symmetric Gram matrix [n, n] (HKH), or its U-statistic form with zero diagonal (Song et al. 2012).

    The unbiased form needs n >= 4; float64 [n, n] out.
    """
    g = _t(gram, name="gram").clone()
    n = g.shape[0]
    if g.shape != (n, n):
        raise ValueError(f"gram must be square, got shape {tuple(g.shape)}")
    if unbiased:
        if n < 4:
            raise ValueError(f"the debiased (U-statistic) estimator needs n >= 4 samples, got {n}")
        g.fill_diagonal_(0.0)
        means = g.sum(0) / (n - 2)
        means = means - means.sum() / (2 * (n - 1))
        g = g - means[:, None] - means[None, :]
        g.fill_diagonal_(0.0)
    else:
        means = g.mean(0)
        means = means - means.mean() / 2
        g = g - means[:, None] - means[None, :]
    return g


def cka_gram(gram_x: ArrayLike, gram_y: ArrayLike, *, debiased: bool = False) -> float:
    """CKA from two Gram matrices [n, n] of the same n inputs (biased, or debiased U-statistic form)."""
    gx, gy = center_gram(gram_x, unbiased=debiased), center_gram(gram_y, unbiased=debiased)
    if gx.shape != gy.shape:
        raise ValueError(f"Gram matrices differ in shape: {tuple(gx.shape)} vs {tuple(gy.shape)}")
    return _ratio((gx * gy).sum(), torch.linalg.norm(gx) * torch.linalg.norm(gy))


# -- feature-space form ---------------------------------------------------------------------------------------
def _debiased_dot(xty: torch.Tensor, ab: torch.Tensor, sa: torch.Tensor, sb: torch.Tensor, n: torch.Tensor):
    """Kornblith's debiased HSIC helper (scaled by n(n-3)): ‖X̃ᵀỸ‖² − n/(n−2) Σaᵢbᵢ + ΣaΣb/((n−1)(n−2))."""
    return xty - n / (n - 2) * ab + sa * sb / ((n - 1) * (n - 2))


def cka_features(x: ArrayLike, y: ArrayLike, *, debiased: bool = False) -> float:
    """Linear CKA in feature space: ‖X̃ᵀỸ‖²_F / (‖X̃ᵀX̃‖_F ‖ỸᵀỸ‖_F), X̃ the column-centred x.

    Args:
        x: [n, p] representation of n inputs; y: [n, q] another representation of the same n inputs.
        debiased: use the U-statistic HSIC (unbiased for finite n; needs n >= 4).
    """
    xt, yt = _paired(x, y)
    xt, yt = xt - xt.mean(0), yt - yt.mean(0)
    xty = torch.linalg.norm(xt.T @ yt) ** 2
    xtx = torch.linalg.norm(xt.T @ xt) ** 2
    yty = torch.linalg.norm(yt.T @ yt) ** 2
    if debiased:
        n = torch.tensor(float(xt.shape[0]), dtype=_F64)
        if n < 4:
            raise ValueError(f"the debiased (U-statistic) estimator needs n >= 4 samples, got {int(n)}")
        a, b = (xt * xt).sum(1), (yt * yt).sum(1)
        xty = _debiased_dot(xty, a @ b, a.sum(), b.sum(), n)
        xtx = _debiased_dot(xtx, a @ a, a.sum(), a.sum(), n)
        yty = _debiased_dot(yty, b @ b, b.sum(), b.sum(), n)
    return _ratio(xty, torch.sqrt(xtx.clamp_min(0)) * torch.sqrt(yty.clamp_min(0)))


def linear_cka(x: ArrayLike, y: ArrayLike, *, debiased: bool = False) -> float:
    """Linear CKA (Kornblith et al. 2019) between x [n, p] and y [n, q] for the same n inputs.

    Uses the Gram form when n < p + q and the feature form otherwise (they agree to rounding).
    Returns a float in [0, 1] (biased form) or roughly [-1, 1] (debiased); nan if a side has zero variance.
    """
    xt, yt = _paired(x, y)
    if xt.shape[0] < xt.shape[1] + yt.shape[1]:
        return cka_gram(gram_linear(xt), gram_linear(yt), debiased=debiased)
    return cka_features(xt, yt, debiased=debiased)


# -- minibatch CKA (Nguyen et al. 2021) -----------------------------------------------------------------------
def hsic_unbiased(gram_x: ArrayLike, gram_y: ArrayLike) -> float:
    """The unbiased HSIC estimator HSIC_1 of Song et al. 2012 from two Gram matrices [n, n], n >= 4.

    HSIC_1 = [tr(K̃L̃) + 1ᵀK̃1·1ᵀL̃1/((n−1)(n−2)) − 2/(n−2)·1ᵀK̃L̃1] / (n(n−3)), K̃, L̃ with zeroed diagonals.
    """
    k, l = _t(gram_x, name="gram_x").clone(), _t(gram_y, name="gram_y").clone()
    n = k.shape[0]
    if k.shape != (n, n) or l.shape != (n, n):
        raise ValueError(f"Gram matrices must both be [n, n], got {tuple(k.shape)} and {tuple(l.shape)}")
    if n < 4:
        raise ValueError(f"the unbiased HSIC estimator needs n >= 4 samples per batch, got {n}")
    k.fill_diagonal_(0.0)
    l.fill_diagonal_(0.0)
    ones_k, ones_l = k.sum(0), l.sum(0)
    val = (k * l).sum() + k.sum() * l.sum() / ((n - 1) * (n - 2)) - 2.0 / (n - 2) * (ones_k @ ones_l)
    return float(val / (n * (n - 3)))


class MinibatchCKA:
    """Streaming minibatch CKA: mean HSIC_1(K_i, L_i) / sqrt(mean HSIC_1(K_i, K_i) · mean HSIC_1(L_i, L_i))."""

    def __init__(self) -> None:
        self.xy = self.xx = self.yy = 0.0
        self.batches = 0

    def update(self, x: ArrayLike, y: ArrayLike) -> None:
        """Add one minibatch: x [n_i, p], y [n_i, q] for the same n_i >= 4 inputs."""
        xt, yt = _paired(x, y)
        kx, ky = gram_linear(xt), gram_linear(yt)
        self.xy += hsic_unbiased(kx, ky)
        self.xx += hsic_unbiased(kx, kx)
        self.yy += hsic_unbiased(ky, ky)
        self.batches += 1

    def value(self) -> float:
        """The estimate so far (nan before any batch)."""
        if self.batches == 0 or self.xx <= 0 or self.yy <= 0:
            return float("nan")
        return self.xy / math.sqrt(self.xx * self.yy)


def minibatch_cka(pairs: Iterable[tuple[ArrayLike, ArrayLike]]) -> float:
    """Minibatch linear CKA (Nguyen et al. 2021) over an iterable of (x_i [n_i, p], y_i [n_i, q]) pairs."""
    acc = MinibatchCKA()
    for x, y in pairs:
        acc.update(x, y)
    return acc.value()


# -- streaming accumulators ------------------------------------------------------------------------------------
def _as_batched(x: ArrayLike, name: str) -> torch.Tensor:
    """[n, p] -> [1, n, p]; [B, t, p] stays (B images of t tokens each)."""
    t = _t(x, ndim=(2, 3), name=name)
    return t[None] if t.ndim == 2 else t


def _mask(mask: ArrayLike | None, shape: tuple[int, int], device: torch.device) -> torch.Tensor | None:
    """[B, t] float64 row mask (1 = keep) or None (all rows kept)."""
    if mask is None:
        return None
    m = torch.as_tensor(mask).to(device=device, dtype=_F64)
    if tuple(m.shape) != shape:
        raise ValueError(f"mask must be [images={shape[0]}, rows={shape[1]}], got {tuple(m.shape)}")
    return m


def _weights(weights: ArrayLike | None, replicates: int, batch: int, device: torch.device) -> torch.Tensor:
    if weights is None:
        return torch.ones(replicates, batch, dtype=_F64, device=device)
    w = _t(weights, name="weights").to(device)
    if tuple(w.shape) != (replicates, batch):
        raise ValueError(f"weights must be [replicates={replicates}, images={batch}], got {tuple(w.shape)}")
    return w


class CovarianceAccumulator:
    """Streaming first and second moments (n, Σx, XᵀX in float64) of one feature space, R replicates at once.

    Rows are shifted by a fixed reference (the first batch's mean) before accumulating, which leaves every
    centred statistic unchanged and avoids cancellation. Memory O(R·p²), independent of the number of rows.
    """

    def __init__(self, dim: int, *, replicates: int = 1, device: str | torch.device = "cpu") -> None:
        if dim < 1 or replicates < 1:
            raise ValueError(f"dim and replicates must be >= 1, got {dim} and {replicates}")
        self.dim, self.replicates, self.device = dim, replicates, torch.device(device)
        self.n = torch.zeros(replicates, dtype=_F64, device=self.device)
        self.sum = torch.zeros(replicates, dim, dtype=_F64, device=self.device)
        self.gram = torch.zeros(replicates, dim, dim, dtype=_F64, device=self.device)
        self.shift: torch.Tensor | None = None

    def update(self, x: ArrayLike, *, weights: ArrayLike | None = None, mask: ArrayLike | None = None) -> None:
        """Add rows. x: [n, p] (one group) or [B, t, p] (B images of t tokens); weights: [R, B] counts per image;
        mask: [B, t] (1 = a row to count, 0 = a padding row that adds nothing), None = every row."""
        xb = _as_batched(x, "x").to(self.device)
        if xb.shape[-1] != self.dim:
            raise ValueError(f"expected {self.dim} features, got {xb.shape[-1]}")
        w = _weights(weights, self.replicates, xb.shape[0], self.device)
        m = _mask(mask, tuple(xb.shape[:2]), self.device)
        if self.shift is None:
            rows = xb.reshape(-1, self.dim) if m is None else xb[m > 0]
            self.shift = rows.mean(0) if rows.shape[0] else torch.zeros(self.dim, dtype=_F64, device=self.device)
        xb = xb - self.shift
        counts = torch.full((xb.shape[0],), float(xb.shape[1]), dtype=_F64, device=self.device)
        if m is not None:
            xb, counts = xb * m[:, :, None], m.sum(1)
        self.n += w @ counts
        self.sum += w @ xb.sum(1)
        self.gram += torch.einsum("rb,bpq->rpq", w, xb.transpose(1, 2) @ xb)

    def replicas(self, index: slice | Sequence[int]) -> "CovarianceAccumulator":
        """A view holding only replicates `index` (shares nothing mutable with this one: slices are copies)."""
        out = CovarianceAccumulator.__new__(CovarianceAccumulator)
        out.dim, out.device, out.shift = self.dim, self.device, self.shift
        out.n, out.sum, out.gram = self.n[index].clone(), self.sum[index].clone(), self.gram[index].clone()
        out.replicates = int(out.n.shape[0])
        return out

    def mean(self) -> torch.Tensor:
        """float64 [R, p] means (nan where a replicate has no rows)."""
        shift = self.shift if self.shift is not None else torch.zeros(self.dim, dtype=_F64, device=self.device)
        return self.sum / self.n[:, None] + shift

    def covariance(self) -> torch.Tensor:
        """float64 [R, p, p] centred covariance (1/n normalisation)."""
        mu = self.sum / self.n[:, None]
        return self.gram / self.n[:, None, None] - mu[:, :, None] * mu[:, None, :]


def domain_cka_from(source: CovarianceAccumulator, target: CovarianceAccumulator) -> np.ndarray:
    """ρ = ⟨Σ_s, Σ_t⟩_F / (‖Σ_s‖_F ‖Σ_t‖_F) per replicate: float64 [R] (nan for a zero covariance)."""
    cs, ct = source.covariance(), target.covariance()
    num = (cs * ct).sum((1, 2))
    den = torch.linalg.matrix_norm(cs) * torch.linalg.matrix_norm(ct)
    return torch.where(den > 0, num / den, torch.full_like(num, float("nan"))).cpu().numpy()


def mean_shift_from(source: CovarianceAccumulator, target: CovarianceAccumulator) -> np.ndarray:
    """‖μ_s − μ_t‖² / (tr Σ_s + tr Σ_t) per replicate: float64 [R] (0 = same mean)."""
    d = source.mean() - target.mean()
    tr = torch.diagonal(source.covariance(), dim1=1, dim2=2).sum(1) + torch.diagonal(
        target.covariance(), dim1=1, dim2=2).sum(1)
    num = (d * d).sum(1)
    return torch.where(tr > 0, num / tr, torch.full_like(num, float("nan"))).cpu().numpy()


def domain_cka(x_source: ArrayLike, x_target: ArrayLike) -> float:
    """Unpaired domain CKA of two token sets of one feature space: x_source [n_s, p], x_target [n_t, p].

    ≈ 1 for two samples of one distribution; lower when the covariance structure differs. Invariant to
    orthogonal transforms and isotropic scaling applied to both sets, and to a mean shift (see `mean_shift`).
    """
    s, t = _t(x_source, name="x_source"), _t(x_target, name="x_target")
    if s.shape[1] != t.shape[1]:
        raise ValueError(f"source and target must share the feature dimension, got {s.shape[1]} and {t.shape[1]}")
    acc_s, acc_t = CovarianceAccumulator(s.shape[1]), CovarianceAccumulator(t.shape[1])
    acc_s.update(s)
    acc_t.update(t)
    return float(domain_cka_from(acc_s, acc_t)[0])


def mean_shift(x_source: ArrayLike, x_target: ArrayLike) -> float:
    """The mean-shift term ‖μ_s − μ_t‖² / (tr Σ_s + tr Σ_t) of two token sets [n_s, p], [n_t, p]."""
    s, t = _t(x_source, name="x_source"), _t(x_target, name="x_target")
    acc_s, acc_t = CovarianceAccumulator(s.shape[1]), CovarianceAccumulator(t.shape[1])
    acc_s.update(s)
    acc_t.update(t)
    return float(mean_shift_from(acc_s, acc_t)[0])


class PairedAccumulator:
    """Streaming moments of two representations x [., p], y [., q] of the same rows, R replicates at once.

    Keeps n, Σx, Σy, XᵀX, YᵀY, XᵀY and, for the debiased form, the row-norm moments Σa², Σab, Σb², Σa·x,
    Σa·y, Σb·x, Σb·y, Σa, Σb (a = ‖x‖², b = ‖y‖² of shifted rows), all float64. `cka()` then equals
    `cka_features` on all rows seen (biased or debiased) up to rounding; memory O(R·(p + q)²).
    """

    def __init__(self, dim_x: int, dim_y: int, *, replicates: int = 1, device: str | torch.device = "cpu") -> None:
        if min(dim_x, dim_y, replicates) < 1:
            raise ValueError(f"dims and replicates must be >= 1, got {dim_x}, {dim_y}, {replicates}")
        self.px, self.py, self.replicates, self.device = dim_x, dim_y, replicates, torch.device(device)
        z = lambda *s: torch.zeros(replicates, *s, dtype=_F64, device=self.device)  # noqa: E731
        self.n = z()
        self.sx, self.sy = z(dim_x), z(dim_y)
        self.xx, self.yy, self.xy = z(dim_x, dim_x), z(dim_y, dim_y), z(dim_x, dim_y)
        self.aa, self.ab, self.bb, self.sa, self.sb = z(), z(), z(), z(), z()
        self.ax, self.ay, self.bx, self.by = z(dim_x), z(dim_y), z(dim_x), z(dim_y)
        self.shift_x: torch.Tensor | None = None
        self.shift_y: torch.Tensor | None = None

    def update(self, x: ArrayLike, y: ArrayLike, *, weights: ArrayLike | None = None,
               mask: ArrayLike | None = None) -> None:
        """Add paired rows: x [n, p] & y [n, q], or x [B, t, p] & y [B, t, q]; weights [R, B] counts per image;
        mask [B, t] (1 = a row to count, 0 = a padding row that adds nothing), None = every row."""
        xb, yb = _as_batched(x, "x").to(self.device), _as_batched(y, "y").to(self.device)
        if xb.shape[:2] != yb.shape[:2] or xb.shape[-1] != self.px or yb.shape[-1] != self.py:
            raise ValueError(f"expected paired rows with {self.px} and {self.py} features, got shapes "
                             f"{tuple(xb.shape)} and {tuple(yb.shape)}")
        w = _weights(weights, self.replicates, xb.shape[0], self.device)
        m = _mask(mask, tuple(xb.shape[:2]), self.device)
        if self.shift_x is None:
            keep = (lambda t: t.reshape(-1, t.shape[-1])) if m is None else (lambda t: t[m > 0])  # noqa: E731
            self.shift_x, self.shift_y = keep(xb).mean(0), keep(yb).mean(0)
        xb, yb = xb - self.shift_x, yb - self.shift_y
        counts = torch.full((xb.shape[0],), float(xb.shape[1]), dtype=_F64, device=self.device)
        if m is not None:
            xb, yb, counts = xb * m[:, :, None], yb * m[:, :, None], m.sum(1)
        xt, yt = xb.transpose(1, 2), yb.transpose(1, 2)
        a, b = (xb * xb).sum(-1), (yb * yb).sum(-1)  # [B, t]
        self.n += w @ counts
        self.sx += w @ xb.sum(1)
        self.sy += w @ yb.sum(1)
        for name, m in (("xx", xt @ xb), ("yy", yt @ yb), ("xy", xt @ yb)):
            getattr(self, name).add_(torch.einsum("rb,bpq->rpq", w, m))
        for name, v in (("aa", (a * a).sum(1)), ("ab", (a * b).sum(1)), ("bb", (b * b).sum(1)),
                        ("sa", a.sum(1)), ("sb", b.sum(1))):
            getattr(self, name).add_(w @ v)
        for name, v in (("ax", torch.einsum("bt,btp->bp", a, xb)), ("ay", torch.einsum("bt,btp->bp", a, yb)),
                        ("bx", torch.einsum("bt,btp->bp", b, xb)), ("by", torch.einsum("bt,btp->bp", b, yb))):
            getattr(self, name).add_(w @ v)

    @staticmethod
    def _sum_centred_norm_products(n, s_ab, ua_vb, va_ub, uv, su, sv, sa, sb, mu_u, mu_v):
        """Σᵢ ‖uᵢ−μu‖² ‖vᵢ−μv‖² from raw moments (all per replicate).

        s_ab = Σ aᵢbᵢ, ua_vb = Σ aᵢ vᵢ (a = ‖u‖², vector in v-space), va_ub = Σ bᵢ uᵢ, uv = Σ uᵢvᵢᵀ,
        su/sv = Σu/Σv, sa/sb = Σa/Σb.
        """
        mu2, mv2 = (mu_u * mu_u).sum(-1), (mu_v * mu_v).sum(-1)
        return (s_ab - 2 * (ua_vb * mu_v).sum(-1) + mv2 * sa - 2 * (va_ub * mu_u).sum(-1)
                + 4 * torch.einsum("rp,rpq,rq->r", mu_u, uv, mu_v) - 2 * mv2 * (mu_u * su).sum(-1)
                + mu2 * sb - 2 * mu2 * (mu_v * sv).sum(-1) + n * mu2 * mv2)

    def cka(self, *, debiased: bool = False) -> np.ndarray:
        """Linear CKA per replicate over all rows seen: float64 [R] (nan where undefined)."""
        n = self.n
        mx, my = self.sx / n[:, None], self.sy / n[:, None]
        cxy = self.xy - n[:, None, None] * mx[:, :, None] * my[:, None, :]
        cxx = self.xx - n[:, None, None] * mx[:, :, None] * mx[:, None, :]
        cyy = self.yy - n[:, None, None] * my[:, :, None] * my[:, None, :]
        xty, xtx, yty = (torch.linalg.matrix_norm(c) ** 2 for c in (cxy, cxx, cyy))
        if debiased:
            f = self._sum_centred_norm_products
            ab = f(n, self.ab, self.ay, self.bx, self.xy, self.sx, self.sy, self.sa, self.sb, mx, my)
            aa = f(n, self.aa, self.ax, self.ax, self.xx, self.sx, self.sx, self.sa, self.sa, mx, mx)
            bb = f(n, self.bb, self.by, self.by, self.yy, self.sy, self.sy, self.sb, self.sb, my, my)
            tr_x, tr_y = torch.diagonal(cxx, dim1=1, dim2=2).sum(1), torch.diagonal(cyy, dim1=1, dim2=2).sum(1)
            xty = _debiased_dot(xty, ab, tr_x, tr_y, n)
            xtx = _debiased_dot(xtx, aa, tr_x, tr_x, n)
            yty = _debiased_dot(yty, bb, tr_y, tr_y, n)
        den = torch.sqrt(xtx.clamp_min(0)) * torch.sqrt(yty.clamp_min(0))
        return torch.where(den > 0, xty / den, torch.full_like(xty, float("nan"))).cpu().numpy()

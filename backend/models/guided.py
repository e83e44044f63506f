"""The colour-guided filter that upscales SAM's soft masks to the frame (numpy + OpenCV only, no torch).

The maths of `backend.models.refine` (He, Sun & Tang's guided filter in He & Sun's fast variant): the per-frame
statistics (`guide_stats`) and the filter of one soft mask on the coarse grid (`guided_filter`). Torch-free on
purpose, so the exported runtime (`backend.export.runtime`) runs the very same code on a robot without torch.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from backend.config_json import JsonConfig, require_int, require_number

__all__ = ["GuidedRefineConfig", "GuideStats", "guide_stats", "guided_filter", "box_mean", "OFF_OBJECT"]


@dataclass(frozen=True)
class GuidedRefineConfig(JsonConfig):
    """The guided filter's parameters.

    Args:
        radius: window radius in full-resolution frame pixels (the window is 2 r + 1 wide).
        eps: regulariser added to the window's colour covariance, in squared [0, 1] colour units; smaller follows
            weaker edges.
        temperature: the logits are divided by it before the sigmoid, so the soft mask keeps a gradient across
            the coarse boundary band instead of a 0/1 step.
        subsample: the linear models are fitted on a grid this many times coarser than the frame (1 = the
            original guided filter).
    """

    radius: int = 16
    eps: float = 1e-4
    temperature: float = 4.0
    subsample: int = 4

    def __post_init__(self) -> None:
        c = "GuidedRefineConfig"
        require_int(self.subsample, c, "subsample", lo=1, hi=256)
        require_int(self.radius, c, "radius", lo=self.subsample, hi=4096)
        require_number(self.eps, c, "eps", lo=1e-12, hi=1e6)
        require_number(self.temperature, c, "temperature", lo=1e-6, hi=1e6)

    @property
    def low_radius(self) -> int:
        """Window radius on the coarse grid."""
        return max(1, int(round(self.radius / self.subsample)))



@dataclass(frozen=True)
class GuideStats:
    """What the filter needs of one frame, as contiguous float32 planes (the full-resolution sums run on them).

    Attributes:
        planes: the frame's R, G, B in [0, 1], each float32[H, W].
        low_planes: the same on the coarse grid, each float32[h, w] (h = ceil(H / subsample)).
        mean_planes: window means of `low_planes`, each float32[h, w].
        inv_planes: the 9 entries (row-major) of the inverse window colour covariance + eps I, each float32[h, w].
        config: the parameters these were computed with.
    """

    planes: tuple[np.ndarray, ...]
    low_planes: tuple[np.ndarray, ...]
    mean_planes: tuple[np.ndarray, ...]
    inv_planes: tuple[np.ndarray, ...]
    config: GuidedRefineConfig

    @property
    def hw(self) -> tuple[int, int]:
        return int(self.planes[0].shape[0]), int(self.planes[0].shape[1])

    @property
    def low_hw(self) -> tuple[int, int]:
        return int(self.low_planes[0].shape[0]), int(self.low_planes[0].shape[1])

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for group in (self.planes, self.low_planes, self.mean_planes, self.inv_planes) for a in group)


def box_mean(x: np.ndarray, r: int) -> np.ndarray:
    """Mean over (2 r + 1)^2 windows of float32[h, w] or [h, w, C], borders mirrored (OpenCV BORDER_REFLECT_101)."""
    k = 2 * r + 1
    if x.ndim == 3 and x.shape[2] > 4:  # OpenCV filters up to 4 channels at once fastest; split larger stacks
        return np.concatenate([box_mean(np.ascontiguousarray(x[..., i:i + 4]), r) for i in range(0, x.shape[2], 4)],
                              axis=2)
    out = cv2.boxFilter(np.ascontiguousarray(x), -1, (k, k), normalize=True, borderType=cv2.BORDER_REFLECT_101)
    return out.reshape(x.shape)


def guide_stats(rgb: np.ndarray, config: GuidedRefineConfig = GuidedRefineConfig()) -> GuideStats:
    """Per-frame part of the filter for an RGB frame uint8[H, W, 3] (a few ms at 640x480)."""
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"guide_stats: expected an HxWx3 RGB frame, got shape {rgb.shape}")
    H, W = rgb.shape[:2]
    full = np.ascontiguousarray(rgb, dtype=np.float32) / np.float32(255.0)
    s = config.subsample
    low_hw = (-(-H // s), -(-W // s))
    low = cv2.resize(full, (low_hw[1], low_hw[0]), interpolation=cv2.INTER_AREA) if s > 1 else full
    r = config.low_radius
    mean = box_mean(low, r)
    iu = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]
    second = box_mean(np.stack([low[..., i] * low[..., j] for i, j in iu], axis=2), r)
    # the window colour covariance + eps I, symmetric: its six entries, inverted in closed form (the adjugate over
    # the determinant, in float64: ~20x faster than np.linalg.inv on the stack of 3x3 matrices)
    k = {(i, j): (second[..., n] - mean[..., i] * mean[..., j]).astype(np.float64) for n, (i, j) in enumerate(iu)}
    for i in range(3):
        k[i, i] += config.eps
    adj = {(0, 0): k[1, 1] * k[2, 2] - k[1, 2] ** 2, (0, 1): k[0, 2] * k[1, 2] - k[0, 1] * k[2, 2],
           (0, 2): k[0, 1] * k[1, 2] - k[0, 2] * k[1, 1], (1, 1): k[0, 0] * k[2, 2] - k[0, 2] ** 2,
           (1, 2): k[0, 1] * k[0, 2] - k[0, 0] * k[1, 2], (2, 2): k[0, 0] * k[1, 1] - k[0, 1] ** 2}
    det = k[0, 0] * adj[0, 0] + k[0, 1] * adj[0, 1] + k[0, 2] * adj[0, 2]
    inv = np.stack([adj[min(i, j), max(i, j)] / det for i in range(3) for j in range(3)], axis=-1).astype(np.float32)
    planes = lambda x: tuple(np.ascontiguousarray(x[..., c]) for c in range(x.shape[-1]))  # noqa: E731
    return GuideStats(planes=planes(full), low_planes=planes(low), mean_planes=planes(mean), inv_planes=planes(inv),
                      config=config)


def guided_filter(p: np.ndarray, stats: GuideStats, *, out: np.ndarray | None = None) -> np.ndarray:
    """The fast guided filter of a soft mask float32[h, w] on the coarse grid, guided by the frame: float32[H, W].

    Filled in only inside the bounding box where the mask can be (see OFF_OBJECT); `out`, when given, must hold
    zeros, since pixels outside the box are left as they are."""
    cfg = stats.config
    r = cfg.low_radius
    H, W = stats.hw
    s = cfg.subsample
    if p.shape != stats.low_hw:
        raise ValueError(f"guided_filter: the soft mask is {p.shape} but the guide's coarse grid is {stats.low_hw}")
    p = np.ascontiguousarray(p, dtype=np.float32)
    I, mI, inv, planes = stats.low_planes, stats.mean_planes, stats.inv_planes, stats.planes
    out = np.zeros((H, W), np.float32) if out is None else out
    mp = box_mean(p, r)
    cov = [box_mean(I[c] * p, r) - mI[c] * mp for c in range(3)]  # window covariance of colour and mask
    a = [inv[3 * i] * cov[0] + inv[3 * i + 1] * cov[1] + inv[3 * i + 2] * cov[2] for i in range(3)]
    b = mp - a[0] * mI[0] - a[1] * mI[1] - a[2] * mI[2]
    ab = [box_mean(x, r) for x in (*a, b)]
    # Full resolution only where the mask can be: the bounding box of the coarse cells where the soft mask or
    # the filter's output on the coarse grid exceeds OFF_OBJECT, grown by a window (elsewhere the output is
    # that of a near-constant input well below 0.5; a test checks the result against the whole frame)
    qc = ab[3] + ab[0] * I[0] + ab[1] * I[1] + ab[2] * I[2]
    on = (p > OFF_OBJECT) | (qc > OFF_OBJECT)
    rows, cols = np.flatnonzero(on.any(1)), np.flatnonzero(on.any(0))
    if not len(rows):
        return out
    g = 2 * r + 1
    y0, y1 = max(rows[0] - g, 0), min(rows[-1] + g + 1, stats.low_hw[0])
    x0, x1 = max(cols[0] - g, 0), min(cols[-1] + g + 1, stats.low_hw[1])
    Y0, Y1, X0, X1 = y0 * s, min(y1 * s, H), x0 * s, min(x1 * s, W)
    up = _upscale_box(ab, (H, W), s, (y0, y1, x0, x1))
    q = out[Y0:Y1, X0:X1]
    np.multiply(up[0], planes[0][Y0:Y1, X0:X1], out=q)
    for c in (1, 2):
        q += up[c] * planes[c][Y0:Y1, X0:X1]
    q += up[3]
    return out


OFF_OBJECT = 0.2  # soft-mask / coarse-output value below which a coarse cell is off the object (threshold 0.5)


def _upscale_box(ab: list[np.ndarray], hw: tuple[int, int], s: int, box: tuple[int, int, int, int]) -> list[np.ndarray]:
    """The full-grid bilinear upscale (cv2.resize, half-pixel centres) of coarse planes float32[h, w], for the
    full-grid pixels of coarse cells y0:y1, x0:x1 only.

    When the frame is exactly `s` times the coarse grid, resizing the crop grown by one coarse cell each side
    by exactly `s` gives the same pixels as resizing the whole grid (every output pixel reads only the two
    cells around it); otherwise the whole grid is resized and cropped."""
    H, W = hw
    h, w = ab[0].shape
    y0, y1, x0, x1 = box
    if s == 1:
        return [x[y0:y1, x0:x1] for x in ab]
    if (h * s, w * s) != (H, W):
        return [cv2.resize(x, (W, H), interpolation=cv2.INTER_LINEAR)[y0 * s:min(y1 * s, H), x0 * s:min(x1 * s, W)]
                for x in ab]
    gy0, gy1, gx0, gx1 = max(y0 - 1, 0), min(y1 + 1, h), max(x0 - 1, 0), min(x1 + 1, w)
    oy, ox = (y0 - gy0) * s, (x0 - gx0) * s
    size = ((gx1 - gx0) * s, (gy1 - gy0) * s)
    return [cv2.resize(np.ascontiguousarray(x[gy0:gy1, gx0:gx1]), size, interpolation=cv2.INTER_LINEAR)
            [oy:oy + (y1 - y0) * s, ox:ox + (x1 - x0) * s] for x in ab]

"""Torch's image resizes as numpy matrices (no torch): what the torch-free runtime uses to match the predictor.

A separable resize of an image X float[H, W] is `Rh @ X @ Rw.T` with one matrix per axis. These build the
matrices of the three resizes the predictor runs through torch, with torch's own index and weight rules:
- `linear_matrix`: `F.interpolate(mode="bilinear", align_corners=False)` (SAM's mask upscale);
- `antialias_matrix`: the same with `antialias=True` (the predictor's image resize; PIL's triangle filter);
- `nearest_exact_index`: `mode="nearest-exact"` (the depth resize, so holes stay holes).
Pixel centres are at half-integers throughout, as in torch.
"""

from __future__ import annotations

import numpy as np

__all__ = ["linear_matrix", "antialias_matrix", "nearest_exact_index", "resize_planes", "geometry_of"]


def linear_matrix(n_in: int, n_out: int) -> np.ndarray:
    """float64[n_out, n_in]: torch's bilinear (align_corners=False, no antialias) along one axis."""
    scale = n_in / n_out
    src = np.maximum((np.arange(n_out) + 0.5) * scale - 0.5, 0.0)
    i0 = np.minimum(np.floor(src).astype(np.int64), n_in - 1)
    i1 = np.minimum(i0 + 1, n_in - 1)
    l1 = src - i0
    m = np.zeros((n_out, n_in))
    rows = np.arange(n_out)
    np.add.at(m, (rows, i0), 1.0 - l1)
    np.add.at(m, (rows, i1), l1)
    return m


def antialias_matrix(n_in: int, n_out: int) -> np.ndarray:
    """float64[n_out, n_in]: torch's antialiased bilinear (align_corners=False) along one axis: a triangle filter
    whose support widens with the downscale factor (torch's `_upsample_bilinear2d_aa`, as PIL)."""
    scale = n_in / n_out
    support = scale if scale >= 1.0 else 1.0
    invscale = 1.0 / scale if scale >= 1.0 else 1.0
    m = np.zeros((n_out, n_in))
    for i in range(n_out):
        center = scale * (i + 0.5)
        xmin = max(int(center - support + 0.5), 0)  # int() truncates toward zero, as torch's cast does
        xmax = min(int(center + support + 0.5), n_in)
        j = np.arange(xmin, xmax)
        w = np.maximum(1.0 - np.abs((j - center + 0.5) * invscale), 0.0)
        total = w.sum()
        m[i, xmin:xmax] = w / total if total > 0 else w
    return m


def nearest_exact_index(n_in: int, n_out: int) -> np.ndarray:
    """int64[n_out]: the source index of each output pixel under torch's `nearest-exact`."""
    scale = n_in / n_out
    return np.minimum(np.floor((np.arange(n_out) + 0.5) * scale).astype(np.int64), n_in - 1)


def resize_planes(x: np.ndarray, rh: np.ndarray, rw: np.ndarray) -> np.ndarray:
    """Apply per-axis matrices to planes float[..., h, w] -> float32[..., H, W] (rh float[H, h], rw float[W, w])."""
    x = np.asarray(x, np.float32)
    out = np.matmul(np.matmul(rh.astype(np.float32), x), rw.T.astype(np.float32))
    return np.ascontiguousarray(out, dtype=np.float32)


def geometry_of(orig_hw: tuple[int, int], image_size: int) -> tuple[int, int]:
    """(height, width) after resizing the longest side of `orig_hw` to `image_size` (the predictor's rounding)."""
    h, w = orig_hw
    s = image_size / max(h, w)
    return int(round(h * s)), int(round(w * s))

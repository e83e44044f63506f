"""Evaluation metrics on full-resolution boolean masks (pure numpy/scipy): IoU and boundary F1.

Boundary F1 (as in DAVIS / the paper): boundary pixels of the prediction and of the ground truth are matched
when within a tolerance; precision = matched predicted boundary / predicted boundary, recall = matched
ground-truth boundary / ground-truth boundary, F1 = 2PR / (P + R). Tolerances: 2 px, and 0.75 % of the image
diagonal (reported separately).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

__all__ = ["iou", "mask_boundary", "boundary_f1", "diagonal_tolerance", "bbox_slices", "DIAG_FRACTION"]

DIAG_FRACTION = 0.0075


def iou(pred: np.ndarray, gt: np.ndarray) -> float:
    """|pred ∩ gt| / |pred ∪ gt| of bool[H, W] masks (1.0 when both are empty)."""
    pred, gt = np.asarray(pred, bool), np.asarray(gt, bool)
    if pred.shape != gt.shape:
        raise ValueError(f"iou: masks differ in shape {pred.shape} vs {gt.shape}")
    union = np.logical_or(pred, gt).sum()
    return 1.0 if union == 0 else float(np.logical_and(pred, gt).sum() / union)


def mask_boundary(mask: np.ndarray) -> np.ndarray:
    """The 1-px inner boundary of a bool[H, W] mask: pixels of the mask with a 4-neighbour outside it (the image
    border counts as outside)."""
    m = np.asarray(mask, bool)
    return m & ~ndimage.binary_erosion(np.pad(m, 1), structure=ndimage.generate_binary_structure(2, 1))[1:-1, 1:-1]


def bbox_slices(mask: np.ndarray) -> tuple[slice, slice] | None:
    """(rows, cols) slices of the tight bounding box of a bool[H, W] mask's True pixels; None when it has none."""
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1)


def diagonal_tolerance(height: int, width: int, fraction: float = DIAG_FRACTION) -> float:
    """`fraction` of the image diagonal, in pixels."""
    return fraction * math.hypot(height, width)


def boundary_f1(pred: np.ndarray, gt: np.ndarray, *, tol_px: float = 2.0) -> tuple[float, float, float]:
    """(F1, precision, recall) of boundary pixels matched within `tol_px` pixels (Euclidean).

    Args:
        pred, gt: bool[H, W] masks at the same (original) resolution.
        tol_px: matching tolerance in pixels.

    Both boundaries empty -> (1, 1, 1); exactly one empty -> (0, 0, 0) with the defined side's value kept.

    Computed inside the bounding box of pred | gt, which holds every boundary pixel of both (outside it both
    masks are False, as beyond the image border), so the distances are those of the full frame, exactly.
    """
    pred, gt = np.asarray(pred, bool), np.asarray(gt, bool)
    if pred.shape != gt.shape:
        raise ValueError(f"boundary_f1: masks differ in shape {pred.shape} vs {gt.shape}")
    box = bbox_slices(pred | gt)
    if box is None:
        return 1.0, 1.0, 1.0
    pred, gt = pred[box], gt[box]
    bp, bg = mask_boundary(pred), mask_boundary(gt)
    n_p, n_g = int(bp.sum()), int(bg.sum())
    if n_p == 0 and n_g == 0:
        return 1.0, 1.0, 1.0
    if n_p == 0 or n_g == 0:
        return 0.0, float(n_p == 0), float(n_g == 0)
    d_to_g = ndimage.distance_transform_edt(~bg)
    d_to_p = ndimage.distance_transform_edt(~bp)
    precision = float((d_to_g[bp] <= tol_px).mean())
    recall = float((d_to_p[bg] <= tol_px).mean())
    f1 = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
    return f1, precision, recall

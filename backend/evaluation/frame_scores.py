"""IoU and boundary F1 of many masks of one frame against its ground truth, with the per-frame work done once.

An interactive click scores every candidate of every compared model against the same frame: the ground-truth
instance masks, their boundaries and the tolerance band around each boundary are the same for all of them, so a
`FrameScorer` computes them once per instance and keeps them. Per mask only its own boundary and band remain.

The numbers are those of `backend.training.metrics` (`iou`, `boundary_f1` with the same tolerance): a boundary
pixel is matched when a pixel of the other boundary lies within `tol_px` (Euclidean, between pixel centres),
which is exactly membership of the other boundary dilated by the disk of radius `tol_px`.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["FrameScorer", "disk"]


def disk(radius: float) -> np.ndarray:
    """uint8[2r+1, 2r+1] structuring element of the integer offsets (dx, dy) with dx² + dy² <= radius²."""
    r = int(np.floor(radius))
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    return (xx * xx + yy * yy <= radius * radius + 1e-9).astype(np.uint8)


_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


def _boundary(mask: np.ndarray) -> np.ndarray:
    """uint8[H, W] 1-px inner boundary: mask pixels with a 4-neighbour outside the mask (the border is outside)."""
    m = mask.view(np.uint8) if mask.dtype == bool else mask.astype(np.uint8)
    inner = cv2.erode(m, _CROSS, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return m & (inner ^ 1)


class FrameScorer:
    """Scores bool[H, W] masks against the instances of one frame (int32[H, W], 0 = background).

    Args:
        instances: the frame's ground-truth instance ids.
        tol_px: boundary F1 matching tolerance in pixels (the project's 2 px).
    """

    def __init__(self, instances: np.ndarray, *, tol_px: float = 2.0) -> None:
        self.instances = np.asarray(instances)
        ids = np.unique(self.instances)
        self.ids = ids[ids > 0].astype(np.int64)
        self.areas = np.bincount(self.instances.ravel(), minlength=int(self.ids.max()) + 1 if self.ids.size else 1)
        self._kernel = disk(tol_px)
        self._gt: dict[int, tuple[np.ndarray, np.ndarray, int, np.ndarray]] = {}

    @property
    def labelled(self) -> bool:
        """Whether the frame has any labelled instance (otherwise `score` returns None)."""
        return bool(self.ids.size)

    def _instance(self, k: int) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
        if k not in self._gt:
            gt = (self.instances == k).view(np.uint8)
            bg = _boundary(gt)
            self._gt[k] = (gt, bg.view(bool), int(bg.sum()), cv2.dilate(bg, self._kernel).view(bool))
        return self._gt[k]

    def score(self, mask: np.ndarray) -> dict[str, float] | None:
        """{"iou", "boundary_f1", "instance_id"} of `mask` against the instance it overlaps most (the first
        instance when it overlaps none); None when the frame has no labelled instance."""
        if not self.ids.size:
            return None
        mask = np.asarray(mask, bool)
        if mask.shape != self.instances.shape:
            raise ValueError(f"FrameScorer.score: mask of shape {mask.shape} for a frame of {self.instances.shape}")
        overlap = np.bincount(self.instances[mask], minlength=len(self.areas))
        overlap[0] = 0
        k = int(np.argmax(overlap)) if overlap.max() > 0 else int(self.ids[0])
        inter = int(overlap[k])
        union = int(mask.sum()) + int(self.areas[k]) - inter
        _, bg, n_g, bg_band = self._instance(k)
        bp = _boundary(mask)
        n_p = int(bp.sum())
        if n_p == 0 or n_g == 0:
            f1 = 1.0 if n_p == n_g == 0 else 0.0
        else:
            precision = float(bg_band[bp.view(bool)].mean())
            recall = float(cv2.dilate(bp, self._kernel).view(bool)[bg].mean())
            f1 = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
        return {"iou": 1.0 if union == 0 else inter / union, "boundary_f1": f1, "instance_id": k}

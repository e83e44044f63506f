"""The pure maths of SAM's automatic mask generator ("segment everything"), as Meta's `segment_anything/utils/amg.py`
defines it: the point grid, the stability score, masks to boxes, box NMS and small-region cleanup.

Tensors in, tensors out; no model, no IO. Boxes are XYXY with inclusive pixel indices (as Meta's
`batched_mask_to_box`), compared as continuous boxes by NMS (as torchvision's `nms`, which Meta calls).
"""

from __future__ import annotations

import numpy as np
import torch
from scipy import ndimage

__all__ = ["point_grid", "stability_score", "masks_to_boxes", "box_nms", "remove_small_regions"]


def point_grid(n_per_side: int) -> np.ndarray:
    """float64[n^2, 2] (x, y) in [0, 1]: the centres of an n x n grid of equal cells, rows of x then y
    (Meta's `build_point_grid`)."""
    if n_per_side < 1:
        raise ValueError(f"point_grid: n_per_side must be >= 1, got {n_per_side}")
    offset = 1 / (2 * n_per_side)
    side = np.linspace(offset, 1 - offset, n_per_side)
    xs = np.tile(side[None, :], (n_per_side, 1))
    ys = np.tile(side[:, None], (1, n_per_side))
    return np.stack([xs, ys], axis=-1).reshape(-1, 2)


def stability_score(logits: torch.Tensor, threshold: float, offset: float) -> torch.Tensor:
    """IoU of the mask binarised at `threshold + offset` with the one at `threshold - offset`.

    Args:
        logits: float[N, H, W] mask logits. Returns float[N] (1 for two empty masks' 0 / 0 is not guarded, as Meta)."""
    inter = (logits > (threshold + offset)).sum(-1, dtype=torch.int32).sum(-1, dtype=torch.int32)
    union = (logits > (threshold - offset)).sum(-1, dtype=torch.int32).sum(-1, dtype=torch.int32)
    return inter / union


def masks_to_boxes(masks: torch.Tensor) -> torch.Tensor:
    """XYXY boxes int64[N, 4] (inclusive pixel indices) of bool[N, H, W] masks; an empty mask gives [0, 0, 0, 0]."""
    if masks.numel() == 0:
        return torch.zeros((*masks.shape[:-2], 4), dtype=torch.int64, device=masks.device)
    h, w = masks.shape[-2:]
    rows, cols = masks.any(dim=-1), masks.any(dim=-2)  # [N, H], [N, W]
    ry = torch.arange(h, device=masks.device)[None]
    cx = torch.arange(w, device=masks.device)[None]
    y1 = torch.where(rows, ry, -1).amax(-1)
    y0 = torch.where(rows, ry, h).amin(-1)
    x1 = torch.where(cols, cx, -1).amax(-1)
    x0 = torch.where(cols, cx, w).amin(-1)
    box = torch.stack([x0, y0, x1, y1], dim=-1)
    empty = (x1 < x0) | (y1 < y0)
    return (box * (~empty)[:, None]).to(torch.int64)


def box_nms(boxes: torch.Tensor, scores: torch.Tensor, iou_threshold: float) -> torch.Tensor:
    """Greedy non-maximum suppression: indices int64[K] of the kept boxes, highest score first.

    Args:
        boxes: float[N, 4] XYXY (areas as continuous boxes, (x1 - x0) * (y1 - y0), as torchvision).
        scores: float[N]. A box is dropped when its IoU with a kept, higher-scored box exceeds `iou_threshold`.
    """
    n = int(boxes.shape[0])
    if n == 0:
        return torch.zeros(0, dtype=torch.int64)
    b = boxes.double().cpu()
    area = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    lt = torch.maximum(b[:, None, :2], b[None, :, :2])
    rb = torch.minimum(b[:, None, 2:], b[None, :, 2:])
    wh = (rb - lt).clamp(min=0)
    inter = wh[..., 0] * wh[..., 1]
    iou = inter / (area[:, None] + area[None, :] - inter)
    order = torch.argsort(scores.double().cpu(), descending=True, stable=True)
    suppressed = torch.zeros(n, dtype=torch.bool)
    keep = []
    over = (iou > iou_threshold).numpy()
    sup = suppressed.numpy()
    for i in order.tolist():
        if sup[i]:
            continue
        keep.append(i)
        sup |= over[i]
    return torch.as_tensor(keep, dtype=torch.int64)


def remove_small_regions(mask: np.ndarray, area_thresh: float, *, mode: str) -> tuple[np.ndarray, bool]:
    """Fill holes ("holes") or drop islands ("islands") smaller than `area_thresh` pixels in bool[H, W] `mask`
    (8-connected regions, as Meta's cv2 version; when every island is small the largest is kept).

    Returns (the new mask, whether anything changed)."""
    if mode not in ("holes", "islands"):
        raise ValueError(f"remove_small_regions: mode must be 'holes' or 'islands', got {mode!r}")
    holes = mode == "holes"
    working = np.asarray(mask, bool) ^ holes
    labels, n = ndimage.label(working, structure=np.ones((3, 3), bool))
    sizes = np.bincount(labels.ravel(), minlength=n + 1)[1:]
    small = [i + 1 for i, s in enumerate(sizes) if s < area_thresh]
    if not small:
        return np.asarray(mask, bool), False
    fill = [0] + small
    if not holes:
        fill = [i for i in range(n + 1) if i not in fill]
        if not fill:  # every island is small: keep the largest
            fill = [int(np.argmax(sizes)) + 1]
    return np.isin(labels, fill), True

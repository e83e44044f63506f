"""Segment everything: SAM's automatic mask generator over a predictor's cached image embedding.

The algorithm and defaults of Meta's `SamAutomaticMaskGenerator` (one crop layer, the whole image): a grid of
`points_per_side`^2 single positive points, decoded `points_per_batch` at a time with SAM's three masks each; the
logits upscaled to the image bilinearly (as SAM's `postprocess_masks`); masks kept whose predicted IoU exceeds
`pred_iou_thresh` and whose stability score (IoU of the mask binarised at +-`stability_score_offset`) reaches
`stability_score_thresh`; box NMS at `box_nms_thresh` with the predicted IoU as score; then, when
`min_mask_region_area` > 0, small holes and islands removed and NMS again preferring masks it left unchanged.

Grid points enter the prompt encoder as Meta's do: normalised grid x image size x the resize scale (Meta's
`apply_coords`, half an input pixel off this project's pixel-centre convention), so the masks are Meta's.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from backend.config_json import JsonConfig, require_int, require_number
from backend.models.amg import box_nms, masks_to_boxes, point_grid, remove_small_regions, stability_score
from backend.models.preprocess import upscale_logits

__all__ = ["EverythingConfig", "segment_everything"]


@dataclass(frozen=True)
class EverythingConfig(JsonConfig):
    """Parameters of the automatic mask generator (Meta's names and defaults).

    Args:
        points_per_side: the grid is points_per_side^2 points over the image.
        points_per_batch: points decoded at once (memory vs speed).
        pred_iou_thresh: keep masks whose predicted IoU is above this.
        stability_score_thresh: keep masks whose stability score is at least this.
        stability_score_offset: logit offset of the stability score.
        box_nms_thresh: box IoU above which the lower-scored of two masks is dropped.
        min_mask_region_area: fill holes / drop islands smaller than this many pixels (0 = off).
    """

    points_per_side: int = 32  # 1024 prompts, Meta's default
    points_per_batch: int = 64  # Meta's default
    pred_iou_thresh: float = 0.88  # Meta's default
    stability_score_thresh: float = 0.95  # Meta's default
    stability_score_offset: float = 1.0  # Meta's default
    box_nms_thresh: float = 0.7  # Meta's default
    min_mask_region_area: int = 0  # Meta's default: no cleanup

    def __post_init__(self) -> None:
        c = "EverythingConfig"
        require_int(self.points_per_side, c, "points_per_side", lo=1, hi=128)
        require_int(self.points_per_batch, c, "points_per_batch", lo=1, hi=65536)
        for f in ("pred_iou_thresh", "stability_score_thresh", "box_nms_thresh"):
            require_number(getattr(self, f), c, f, lo=0.0, hi=1.0)
        require_number(self.stability_score_offset, c, "stability_score_offset", lo=0.0, hi=1e6)
        require_int(self.min_mask_region_area, c, "min_mask_region_area", lo=0, hi=10**9)


def _postprocess_small_regions(masks: torch.Tensor, scores: torch.Tensor, boxes: torch.Tensor, min_area: int,
                               nms_thresh: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Meta's `postprocess_small_regions`: clean every mask, NMS preferring unchanged ones, keep the cleaned masks
    of the survivors. Returns (kept indices, masks bool[N, H, W] with the survivors' cleaned)."""
    cleaned, unchanged = [], []
    for m in masks.numpy():
        m2, c1 = remove_small_regions(m, min_area, mode="holes")
        m2, c2 = remove_small_regions(m2, min_area, mode="islands")
        cleaned.append(torch.from_numpy(m2))
        unchanged.append(float(not (c1 or c2)))
    new = torch.stack(cleaned)
    keep = box_nms(masks_to_boxes(new).float(), torch.tensor(unchanged), nms_thresh)
    out = masks.clone()
    for i in keep.tolist():
        if unchanged[i] == 0.0:
            out[i] = new[i]
    return keep, out


def segment_everything(predictor: Any, config: EverythingConfig = EverythingConfig()) -> list[dict[str, Any]]:
    """Every object SAM finds on the predictor's current image (set it first with `set_image`).

    Returns one dict per mask, highest-ranked first (Meta's record fields): "segmentation" bool[H, W], "area"
    (pixels), "bbox" XYWH (inclusive pixel box, as Meta), "predicted_iou", "stability_score", "point_coords"
    [[x, y]] (the grid point, Meta's continuous image coordinates). `segment_everything_timed` also returns
    the call's timings.
    """
    return segment_everything_timed(predictor, config)[0]


def segment_everything_timed(predictor: Any, config: EverythingConfig = EverythingConfig()
                             ) -> tuple[list[dict[str, Any]], dict[str, float]]:
    """`segment_everything` and its timings {"decode_ms", "filter_ms", "total_ms"} (the embedding is cached)."""
    t0 = time.perf_counter()
    geo = predictor.geometry
    h, w = geo.orig_hw
    points = point_grid(config.points_per_side) * np.array([w, h], np.float64)
    scale = np.array([geo.resized_hw[1] / w, geo.resized_hw[0] / h])
    kept_masks, kept_iou, kept_stab, kept_pts = [], [], [], []
    decode_s = 0.0
    for start in range(0, len(points), config.points_per_batch):
        pts = points[start:start + config.points_per_batch]
        t1 = time.perf_counter()
        low, iou = predictor.decode_points(pts * scale)  # [B, 3, h, w], [B, 3]
        decode_s += time.perf_counter() - t1
        iou = iou.flatten()
        pts_rep = torch.as_tensor(np.repeat(pts, low.shape[1], axis=0))
        keep = iou > config.pred_iou_thresh if config.pred_iou_thresh > 0 else torch.ones_like(iou, dtype=torch.bool)
        # the IoU filter needs no mask: only the masks it keeps are upscaled (Meta upscales all of them first)
        logits = upscale_logits(low.flatten(0, 1)[keep], geo)  # [kept, H, W]
        iou, pts_rep = iou[keep], pts_rep[keep]
        stab = stability_score(logits, 0.0, config.stability_score_offset)
        if config.stability_score_thresh > 0:
            keep = stab >= config.stability_score_thresh
            logits, iou, pts_rep, stab = logits[keep], iou[keep], pts_rep[keep], stab[keep]
        kept_masks.append(logits > 0.0)
        kept_iou.append(iou)
        kept_stab.append(stab)
        kept_pts.append(pts_rep)
    masks = torch.cat(kept_masks) if kept_masks else torch.zeros((0, h, w), dtype=torch.bool)
    iou, stab, pts = torch.cat(kept_iou), torch.cat(kept_stab), torch.cat(kept_pts)
    boxes = masks_to_boxes(masks)
    keep = box_nms(boxes.float(), iou, config.box_nms_thresh)
    masks, iou, stab, pts, boxes = masks[keep], iou[keep], stab[keep], pts[keep], boxes[keep]
    if config.min_mask_region_area > 0 and len(masks):
        keep, masks = _postprocess_small_regions(masks, iou, boxes, config.min_mask_region_area,
                                                 config.box_nms_thresh)
        masks, iou, stab, pts = masks[keep], iou[keep], stab[keep], pts[keep]
        boxes = masks_to_boxes(masks)
    out = []
    for i in range(len(masks)):
        x0, y0, x1, y1 = (int(v) for v in boxes[i])
        out.append({"segmentation": masks[i].numpy(), "area": int(masks[i].sum()),
                    "bbox": [x0, y0, x1 - x0, y1 - y0], "predicted_iou": float(iou[i]),
                    "stability_score": float(stab[i]), "point_coords": [[float(v) for v in pts[i]]]})
    total = time.perf_counter() - t0
    return out, {"decode_ms": decode_s * 1e3, "filter_ms": (total - decode_s) * 1e3, "total_ms": total * 1e3}

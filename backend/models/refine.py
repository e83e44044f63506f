"""Edge-aware mask refinement: SAM's low-res mask logits, upscaled through a colour-guided filter (numpy + OpenCV).

SAM decodes masks on a grid 4x finer than its image embedding but coarser than its input (256 px for ViT-B's
1024 px input, 192 px for sam-tiny's 384 px), so at a 640x480 frame one logit covers 2.5 (ViT-B) to 3.3 (sam-tiny)
frame pixels; the bilinear upscale rounds corners and misses thin parts. The guided filter of He, Sun & Tang (ECCV 2010, TPAMI 2013) fits, in every
window, a linear model from the frame's colour to the soft mask, so the upscaled mask follows the frame's colour
edges; the fast variant (He & Sun 2015, arXiv:1505.00996) fits it on a `subsample`-times coarser grid and only
applies it at full resolution, which is what lets the low-res logits go in without a full-resolution upscale.

`guide_stats(rgb)` holds what depends on the frame alone (once per frame; the predictor keeps its last 4 frames');
`refine_logits(low_res, geo, stats)` refines any number of masks of that frame at once.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from backend.models.guided import OFF_OBJECT, GuidedRefineConfig, GuideStats, box_mean, guide_stats, guided_filter
from backend.models.preprocess import InputGeometry, upscale_logits

__all__ = ["GuidedRefineConfig", "GuideStats", "guide_stats", "frame_masks", "refine_masks", "refine_logits",
           "guided_filter", "box_mean", "OFF_OBJECT"]


def _low_grid_logits(low_res: torch.Tensor, geo: InputGeometry, low_hw: tuple[int, int]) -> torch.Tensor:
    """SAM's low-res logits float[K, h0, w0] on the filter's coarse grid float32[K, h, w]: one bilinear resize of
    the padded square to the coarse grid's scale, then the crop of the image (SAM's own upscale does the same in
    two steps at the input and frame sizes; at the coarse grid one is enough)."""
    side = max(1, int(round(geo.image_size * max(low_hw[0] / geo.resized_hw[0], low_hw[1] / geo.resized_hw[1]))))
    x = low_res.detach().float().cpu().reshape(-1, 1, *low_res.shape[-2:])
    x = F.interpolate(x, size=(side, side), mode="bilinear", align_corners=False)[:, 0, : low_hw[0], : low_hw[1]]
    if tuple(x.shape[-2:]) != tuple(low_hw):  # rounding left the crop a cell short: resize the rest
        x = F.interpolate(x[:, None], size=low_hw, mode="bilinear", align_corners=False)[:, 0]
    return x.contiguous()


def frame_masks(low_res: torch.Tensor, geo: InputGeometry, stats: GuideStats | None) -> np.ndarray:
    """Masks bool[K, H, W] at the frame from SAM's low-res logits float[K, h0, w0]: through the guided filter
    when `stats` (the frame's) are given, else SAM's bilinear upscale (logits > 0). The one place the
    predictor and the evaluator turn logits into masks."""
    if stats is None:
        return (upscale_logits(low_res.detach().float().cpu(), geo) > 0).numpy()
    return refine_masks(low_res, geo, stats)


def refine_masks(low_res: torch.Tensor, geo: InputGeometry, stats: GuideStats) -> np.ndarray:
    """Refined masks bool[K, H, W] from SAM's low-res logits float[K, h0, w0] (the filter's output above 0.5).

    `geo` maps the model input back to the frame (as for `upscale_logits`); `stats` are that frame's."""
    return refine_logits(low_res, geo, stats) > 0.5


def refine_logits(low_res: torch.Tensor, geo: InputGeometry, stats: GuideStats) -> np.ndarray:
    """Refined soft masks float32[K, H, W] (threshold at 0.5) from SAM's low-res logits float[K, h0, w0].

    `geo` maps the model input back to the frame (as for `upscale_logits`); `stats` are that frame's. The
    values are the guided filter's output, about 0 off the object and 1 on it (not clipped), filled in only
    inside the bounding box where the mask can be (0 elsewhere, see OFF_OBJECT)."""
    if tuple(geo.orig_hw) != stats.hw:
        raise ValueError(f"refine_logits: the masks are for a {tuple(geo.orig_hw)} frame but the guide is {stats.hw}")
    cfg = stats.config
    lead = tuple(low_res.shape[:-2])
    p_all = torch.sigmoid(_low_grid_logits(low_res, geo, stats.low_hw) / cfg.temperature).numpy()
    out = np.zeros((len(p_all), *stats.hw), np.float32)
    for k, p in enumerate(p_all):
        guided_filter(p, stats, out=out[k])
    return out.reshape(*lead, *stats.hw)

"""Segmentation losses (pure torch): L = dice + BCE + λ·L_edge, with L_edge the BCE restricted to the
ground-truth boundary band (Sobel on the mask, 2 px wide).

All functions take mask logits float[..., H, W] and targets bool[..., H, W] at the same resolution and
return per-mask losses float[...] (reduce them yourself, e.g. over valid prompts).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["boundary_band", "dice_loss", "bce_loss", "edge_loss", "segmentation_loss", "iou_head_loss", "hard_iou"]

_SOBEL_X = torch.tensor([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]])


def boundary_band(target: torch.Tensor, *, width: int = 2) -> torch.Tensor:
    """Pixels where the Sobel gradient of the mask is non-zero, i.e. the `width`-px band straddling its boundary.

    A 3x3 Sobel on a binary mask responds on both sides of the edge (2 px); `width` > 2 dilates that band by
    (width - 2) // 2 px on each side. Input bool[..., H, W]; output bool[..., H, W]. The image border is not a
    boundary (replicate padding).
    """
    lead, (h, w) = target.shape[:-2], target.shape[-2:]
    x = target.reshape(-1, 1, h, w).float()
    k = torch.stack([_SOBEL_X, _SOBEL_X.T])[:, None].to(x)
    g = F.conv2d(F.pad(x, (1, 1, 1, 1), mode="replicate"), k)
    band = (g.abs().sum(1, keepdim=True) > 0).float()
    r = (width - 2) // 2
    if r > 0:
        band = F.max_pool2d(band, 2 * r + 1, stride=1, padding=r)
    return band.reshape(*lead, h, w) > 0


def dice_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Soft dice 1 - (2|p∩t| + 1) / (|p| + |t| + 1) per mask, float[...]."""
    p, t = logits.sigmoid(), target.float()
    inter = (p * t).sum(dim=(-1, -2))
    return 1 - (2 * inter + 1) / (p.sum(dim=(-1, -2)) + t.sum(dim=(-1, -2)) + 1)


def bce_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Pixel-mean binary cross-entropy per mask, float[...]."""
    return F.binary_cross_entropy_with_logits(logits, target.float(), reduction="none").mean(dim=(-1, -2))


def edge_loss(logits: torch.Tensor, target: torch.Tensor, *, width: int = 2) -> torch.Tensor:
    """BCE averaged over the ground-truth boundary band only (0 for a mask without boundary), float[...]."""
    band = boundary_band(target, width=width).float()
    pix = F.binary_cross_entropy_with_logits(logits, target.float(), reduction="none")
    return (pix * band).sum(dim=(-1, -2)) / band.sum(dim=(-1, -2)).clamp(min=1)


def segmentation_loss(logits: torch.Tensor, target: torch.Tensor, *, edge_weight: float = 0.5,
                      band_px: int = 2) -> torch.Tensor:
    """dice + BCE + edge_weight * edge per mask, float[...]."""
    loss = dice_loss(logits, target) + bce_loss(logits, target)
    if edge_weight > 0:
        loss = loss + edge_weight * edge_loss(logits, target, width=band_px)
    return loss


def hard_iou(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """IoU of (logits > 0) with the target per mask, float[...] (1 when both are empty)."""
    pred = logits > 0
    inter = (pred & target).sum(dim=(-1, -2)).float()
    union = (pred | target).sum(dim=(-1, -2)).float()
    return torch.where(union > 0, inter / union.clamp(min=1), torch.ones_like(inter))


def iou_head_loss(pred_iou: torch.Tensor, logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """MSE between SAM's predicted IoU float[...] and the measured IoU of its mask, float[...]."""
    return (pred_iou - hard_iou(logits.detach(), target)) ** 2

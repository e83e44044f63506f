"""The loss of one batch of prompted masks, shared by fine-tuning and pretraining.

Every image is encoded once and decodes P prompts: the first P - n_box are one positive point (SAM's 3 masks, the
loss of the best one: min-loss), the rest a box (one mask); the IoU head learns the measured IoU of each mask; and
with probability `correction_prob` a second round adds one corrective click per prompt from its larger error
region, fed back with the previous low-res logits (SAM's iterative training).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np
import torch
import torch.nn.functional as F

from backend.training.losses import hard_iou, iou_head_loss
from backend.training.prompts import corrective_points

__all__ = ["Decoder", "prompted_loss", "upsample", "masked_mean"]

MaskLoss = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
"""Per-mask loss: logits float[..., S, S], target bool[..., S, S] -> float[...]."""


class Decoder(Protocol):
    """Prompt encoder + mask decoder on an image embedding (`AdaptedSAM.decode`, `decode_prompts`)."""

    def __call__(self, emb: torch.Tensor, *, points: torch.Tensor | None = None, labels: torch.Tensor | None = None,
                 boxes: torch.Tensor | None = None, masks: torch.Tensor | None = None, multimask: bool = False
                 ) -> tuple[torch.Tensor, torch.Tensor]: ...


def upsample(low: torch.Tensor, S: int) -> torch.Tensor:
    """Low-res mask logits float[..., h, w] -> float32[..., S, S] at the model input (bilinear)."""
    lead = low.shape[:-2]
    return F.interpolate(low.reshape(-1, 1, *low.shape[-2:]).float(), size=(S, S), mode="bilinear",
                         align_corners=False).reshape(*lead, S, S)


def masked_mean(x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Mean of `x` over the entries where `valid` (0 when none is)."""
    v = valid.float()
    return (x * v).sum() / v.sum().clamp(min=1)


def prompted_loss(decode: Decoder, emb: torch.Tensor, batch: dict[str, torch.Tensor], *, n_box: int,
                  mask_loss: MaskLoss, iou_weight: float, correction_prob: float, rng: np.random.Generator
                  ) -> tuple[torch.Tensor, dict[str, float]]:
    """Mean over valid prompts of mask loss + iou_weight * IoU-head MSE, plus the correction round's mask loss.

    Args:
        decode: the model's decoder.
        emb: image embeddings float[B, C, h, w] (with gradient).
        batch: masks bool[B, P, S, S], points float[B, P, 2] (x, y), boxes float[B, P, 4] XYXY (input pixels),
            valid bool[B, P].
        n_box: how many of the P prompts (the last ones) are boxes.
        mask_loss: per-mask loss (e.g. `segmentation_loss`).
        rng: draws whether this batch has a correction round, and its clicks.

    Returns: (scalar loss, stats: loss_mask, loss_points, loss_boxes, iou_points, loss_correction, loss).
    """
    S = batch["masks"].shape[-1]
    B, P = batch["points"].shape[:2]
    n_pt = P - n_box
    valid, gt = batch["valid"], batch["masks"]
    stats: dict[str, float] = {}
    mask_l, iou_l, prev_low, prev_up = [], [], [], []
    if n_pt:
        lm, iou = decode(emb, points=batch["points"][:, :n_pt, None], multimask=True,
                         labels=torch.ones(B, n_pt, 1, dtype=torch.long, device=emb.device))
        up = upsample(lm, S)
        tg = gt[:, :n_pt, None].expand_as(up)
        l3 = mask_loss(up, tg)  # [B, n_pt, 3]
        best = l3.argmin(-1)
        mask_l.append(l3.gather(-1, best[..., None])[..., 0])
        iou_l.append(iou_head_loss(iou.float(), up, tg).mean(-1))
        idx = best[..., None, None, None]
        prev_low.append(lm.gather(2, idx.expand(-1, -1, 1, *lm.shape[-2:])))
        prev_up.append(up.gather(2, idx.expand(-1, -1, 1, S, S)))
        stats["loss_points"] = float(masked_mean(mask_l[-1].detach(), valid[:, :n_pt]))
        stats["iou_points"] = float(masked_mean(hard_iou(up.detach(), tg).max(-1).values, valid[:, :n_pt]))
    if n_box:
        lm, iou = decode(emb, boxes=batch["boxes"][:, n_pt:], multimask=False)
        up = upsample(lm, S)
        tg = gt[:, n_pt:, None]
        mask_l.append(mask_loss(up, tg)[..., 0])
        iou_l.append(iou_head_loss(iou.float(), up, tg)[..., 0])
        prev_low.append(lm)
        prev_up.append(up)
        stats["loss_boxes"] = float(masked_mean(mask_l[-1].detach(), valid[:, n_pt:]))
    masks_l, ious_l = torch.cat(mask_l, 1), torch.cat(iou_l, 1)
    total = masked_mean(masks_l + iou_weight * ious_l, valid)
    stats["loss_mask"] = float(masked_mean(masks_l.detach(), valid))
    if rng.random() < correction_prob and bool(valid.any()):
        corr = _correction_round(decode, emb, batch, n_pt, torch.cat(prev_low, 1).detach(),
                                 torch.cat(prev_up, 1).detach(), mask_loss, rng)
        total = total + corr
        stats["loss_correction"] = float(corr.detach())
    stats["loss"] = float(total.detach())
    return total, stats


def _correction_round(decode: Decoder, emb: torch.Tensor, batch: dict[str, torch.Tensor], n_pt: int,
                      prev_low: torch.Tensor, prev_up: torch.Tensor, mask_loss: MaskLoss,
                      rng: np.random.Generator) -> torch.Tensor:
    """Mask loss after one corrective click per valid prompt; the first round's best logits are fed back.

    prev_low float[B, P, 1, h, w], prev_up float[B, P, 1, S, S]; prompts are flattened into the batch.
    """
    S = prev_up.shape[-1]
    B, P = batch["points"].shape[:2]
    low = prev_low.reshape(B * P, 1, *prev_low.shape[-2:])
    flat_gt = batch["masks"].reshape(B * P, S, S)
    cpts, clab = corrective_points(prev_up.reshape(B * P, S, S), flat_gt, rng)
    cpts, clab = cpts.to(emb.device), clab.to(emb.device)
    emb_r = emb.repeat_interleave(P, 0)
    is_pt = (torch.arange(P, device=emb.device) < n_pt).repeat(B)
    fvalid = batch["valid"].reshape(-1)
    l2 = torch.zeros(B * P, device=emb.device)
    ip = (is_pt & fvalid).nonzero()[:, 0]
    if len(ip):  # point prompts: the first click and the correction together
        first = batch["points"].reshape(B * P, 1, 2)[ip]
        pts = torch.cat([first, cpts[ip, None]], 1)[:, None]  # [n, 1, 2, 2]
        lab = torch.stack([torch.ones_like(clab[ip]), clab[ip]], 1)[:, None]
        lm, _ = decode(emb_r[ip], points=pts, labels=lab, masks=low[ip], multimask=False)
        l2[ip] = mask_loss(upsample(lm, S)[:, 0, 0], flat_gt[ip])
    ib = (~is_pt & fvalid).nonzero()[:, 0]
    if len(ib):  # box prompts: the box and the correction
        lm, _ = decode(emb_r[ib], points=cpts[ib, None, None], labels=clab[ib, None, None],
                       boxes=batch["boxes"].reshape(B * P, 1, 4)[ib], masks=low[ib], multimask=False)
        l2[ib] = mask_loss(upsample(lm, S)[:, 0, 0], flat_gt[ib])
    return masked_mean(l2, fvalid)

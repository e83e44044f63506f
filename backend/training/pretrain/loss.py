"""The pretraining loss: the shared `prompted_loss` (points with 3-mask min-loss, boxes, IoU head, a corrective-click
round) on a plain SamModel, with dice + BCE masks and the IoU head's gradient into the trunk scaled down."""

from __future__ import annotations

import functools

import numpy as np
import torch
from torch import nn

from backend.training.losses import segmentation_loss
from backend.training.model import decode_prompts
from backend.training.pretrain.config import PretrainConfig
from backend.training.prompt_loss import prompted_loss

__all__ = ["training_loss", "iou_head_grad_scale"]


class _ScaleGrad(torch.autograd.Function):
    """Identity forward; multiplies the gradient by `factor` backward."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, factor: float) -> torch.Tensor:  # type: ignore[override]
        ctx.factor = factor
        return x.view_as(x)

    @staticmethod
    def backward(ctx, g: torch.Tensor):  # type: ignore[override]
        return g * ctx.factor, None


class iou_head_grad_scale:  # noqa: N801 - used as a context manager
    """While active, the IoU head's input passes `factor` times its gradient back into the decoder trunk."""

    def __init__(self, model: nn.Module, factor: float) -> None:
        self.head, self.factor, self.handle = model.mask_decoder.iou_prediction_head, factor, None

    def __enter__(self) -> "iou_head_grad_scale":
        if self.factor != 1.0:
            self.handle = self.head.register_forward_pre_hook(
                lambda _m, args: (_ScaleGrad.apply(args[0], self.factor), *args[1:]))
        return self

    def __exit__(self, *exc) -> None:
        if self.handle is not None:
            self.handle.remove()


def training_loss(model: nn.Module, batch: dict[str, torch.Tensor], cfg: PretrainConfig, rng: np.random.Generator
                  ) -> tuple[torch.Tensor, dict[str, float]]:
    """SAM-style loss of one `NaturalStream` batch on a SamModel: half the prompts points, half boxes.

    Returns (scalar loss, stats: loss_points, loss_boxes, iou_points, loss_correction when drawn, loss, ...).
    """
    with iou_head_grad_scale(model, cfg.iou_trunk_grad):
        # not get_image_embeddings(): transformers wraps it in torch.no_grad(), which would freeze the encoder
        emb = model.vision_encoder(pixel_values=batch["image"])[0]
        P = batch["points"].shape[1]
        return prompted_loss(functools.partial(decode_prompts, model), emb, batch, n_box=P - P // 2,
                             mask_loss=functools.partial(segmentation_loss, edge_weight=0.0),
                             iou_weight=cfg.iou_loss_weight, correction_prob=cfg.correction_prob, rng=rng)

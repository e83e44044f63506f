"""Held-out evaluation of pretraining: natural images from seeds never trained on, prompted deterministically (the
interior point farthest from the boundary, the tight box), at the input size and as 640x480 camera frames."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from backend.training.losses import hard_iou
from backend.training.model import decode_prompts
from backend.training.pretrain.stream import make_sample
from backend.training.prompt_loss import upsample

__all__ = ["EVAL_SEED", "CAMERA_EVAL_SEED", "CAMERA_WH", "evaluate_natural", "evaluate_heldout", "prompt_overlap"]

CAMERA_WH = (640, 480)  # the held-out "camera" protocol: rendered at this size, resized to the model input
EVAL_SEED = 990_001  # never used for training images (training streams use seeds < 2**31 from the run seed)
CAMERA_EVAL_SEED = 990_002


@torch.no_grad()
def evaluate_natural(model: nn.Module, *, n_images: int = 48, seed: int = EVAL_SEED, prompts: int = 4,
                     render_wh: tuple[int, int] | None = None) -> dict[str, float]:
    """Held-out mIoU at input resolution: point (farthest interior point; mask chosen by the IoU head and the
    best of 3), and tight box. Images from `seed` (never used in training), full complexity, rendered at
    `render_wh` (width, height) and resized to the input, or at 4:3 of the input size when None.
    `prompt_overlap`: mean IoU between the box masks of different objects in one image (0 for ground truth,
    1 for a model that ignores where it is prompted)."""
    model.eval()
    S = model.repsam_spec.image_size
    rng = np.random.default_rng(seed)
    res: dict[str, list[float]] = {"point": [], "point_best3": [], "box": []}
    overlap: list[float] = []
    for _ in range(n_images):
        s = make_sample(rng, S, prompts, 1.0, deterministic=True, render_wh=render_wh)
        v = s["valid"]
        if not v.any():
            continue
        emb = model.get_image_embeddings(s["image"][None])
        lm, iou = decode_prompts(model, emb, points=s["points"][None, :, None],
                                 labels=torch.ones(1, prompts, 1, dtype=torch.long), multimask=True)
        up = upsample(lm, S)[0]
        tg = s["masks"][:, None].expand_as(up)
        ious = hard_iou(up, tg)  # [P,3]
        pick = iou[0].argmax(-1)
        res["point"] += ious.gather(-1, pick[:, None])[:, 0][v].tolist()
        res["point_best3"] += ious.max(-1).values[v].tolist()
        lm, _ = decode_prompts(model, emb, boxes=s["boxes"][None], multimask=False)
        box_logits = upsample(lm, S)[0, :, 0]
        res["box"] += hard_iou(box_logits, s["masks"])[v].tolist()
        overlap += prompt_overlap(box_logits > 0, s["masks"], v)
    model.train()
    out = {f"{k}_miou": float(np.mean(v)) for k, v in res.items()} | {"n_masks": len(res["point"])}
    return out | {"prompt_overlap": float(np.mean(overlap)) if overlap else float("nan")}


def evaluate_heldout(model: nn.Module, *, n_images: int = 48) -> dict[str, float]:
    """Both held-out protocols: images rendered at the input size (`point_miou`, `box_miou`, ...) and camera
    frames rendered at 640x480 then resized, as bench_sam_tiny.py feeds them (`camera_point_miou`, ...)."""
    m = evaluate_natural(model, n_images=n_images)
    cam = evaluate_natural(model, n_images=n_images, seed=CAMERA_EVAL_SEED, render_wh=CAMERA_WH)
    return m | {f"camera_{k}": v for k, v in cam.items()}


def prompt_overlap(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> list[float]:
    """IoU between the predicted masks of every pair of prompts on different objects of one image, list[float].

    Ground-truth instances are disjoint (0); a model that ignores its prompt and returns the same foreground for
    every prompt scores 1. pred, target bool[P,S,S]; valid bool[P].
    """
    out = []
    idx = [i for i in range(len(pred)) if valid[i]]
    for a in idx:
        for b in idx:
            if a < b and not torch.equal(target[a], target[b]):
                union = (pred[a] | pred[b]).sum()
                out.append(float((pred[a] & pred[b]).sum() / union) if union > 0 else 0.0)
    return out

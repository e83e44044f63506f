"""Pretrain the embedded `sam-tiny` on the synthetic natural source domain, SAM-style, resumably.

    python -m backend.models.pretrain [--steps N] [--workspace sessions] [--eval-every 500] [--rewarm --lr 3e-4 --warmup 50]

Recipe (what made a small SAM learn on 2 CPU cores): a 3-conv stem, many prompts per image decoded through one
image embedding (half single points with the 3-mask min-loss, half boxes), an IoU-head loss weighted 10, one
corrective-click round fed back with the previous mask logits, a curriculum from 1-4 objects to cluttered
scenes, AdamW with warmup + cosine, and data generated on the fly in a worker process, rendered at sizes from the
input's up to camera frames (640 px) and resized to the input like any frame.

A run can be cut off at any moment: a full checkpoint (weights, optimizer, step) is written atomically to the
workspace every `ckpt_every` steps and the run resumes from it; without one it starts from the weights shipped in
the repo (`backend/models/weights/sam-tiny.safetensors`, whose card records the step) with a fresh optimizer.
Whenever the held-out metric `select_on` improves (default: point mIoU on 640x480 renders, the protocol of
bench/bench_sam_tiny.py), the shipped weights and their card are replaced; an evaluation that does not beat them is
appended to the card's `not_kept` list, so a cycle that lost still leaves its numbers in the repository.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import time
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from scipy import ndimage

from backend.atomic import atomic_write_bytes, atomic_write_json
from backend.data.synthetic.natural import NaturalConfig, render_natural
from backend.models.embedded import card_path, embedded_metrics, load_state_into, save_embedded, weights_path
from backend.models.preprocess import prepare_image
from backend.models.registry import FOURIER_SCALE, build_model, model_spec

__all__ = ["PretrainConfig", "broken_fourier", "default_render_sides", "evaluate_heldout", "evaluate_natural", "pretrain",
           "record_not_kept", "restart_prompt_side", "save_checkpoint"]

SELECT_KEYS = ("camera_point_miou", "point_miou")
DEFAULT_RENDER_SIDES = (384, 512, 640)  # with the input side, see default_render_sides
CAMERA_WH = (640, 480)  # the held-out "camera" protocol: rendered at this size, resized to the model input
EVAL_SEED = 990_001  # never used for training images (training streams use seeds < 2**31 from the run seed)
CAMERA_EVAL_SEED = 990_002
# learning-curve stage labels (scripts/write_model_card.py explains each stage by them)
FOURIER_BUG_STAGE = "std-64 Fourier matrix (bug)"
FIXED_FOURIER_STAGE = "fixed Fourier matrix"
MIXED_RENDER_STAGE_PREFIX = "renders "
INPUT_CHANGE_STAGE_PREFIX = "input "  # the evaluation recording a change of input size (scripts/resize_embedded.py)
# card fields a run keeps from the card it resumed from: `input_resized`, the changes of input size [{step, from_px, to_px}]
CARRIED_CARD_KEYS = ("input_resized",)


def curve_stage(cfg: PretrainConfig) -> str:
    """The learning-curve stage label of evaluations made under `cfg`."""
    size = model_spec(cfg.model).image_size
    if max(cfg.render_sides) > size:
        return f"{MIXED_RENDER_STAGE_PREFIX}{min(cfg.render_sides)}-{max(cfg.render_sides)} px, resized"
    return FIXED_FOURIER_STAGE


@dataclass
class PretrainConfig:
    """Pretraining recipe of `sam-tiny`.

    Args:
        model: registry name to pretrain.
        steps: total optimisation steps of the schedule (a run may stop earlier and resume).
        batch_images: images per step (each encoder pass is amortised over `prompts_per_image` prompts).
        prompts_per_image: prompts per image, half points and half boxes.
        lr: peak AdamW learning rate; weight_decay: AdamW weight decay.
        warmup: linear warmup steps; min_lr_ratio: cosine floor as a fraction of lr.
        iou_loss_weight: weight of the IoU-head MSE (1 left the head picking poor masks; 10 fixed it).
        iou_trunk_grad: factor on the IoU loss's gradient where it leaves the IoU head for the shared decoder and
            encoder. At 1, the weighted IoU term's gradient is ~10x the mask loss's and, after clipping, starves
            the masks; 0.1 gives the trunk SAM's weight-1 IoU loss while the head still learns at weight 10.
        correction_prob: probability per step of one corrective-click round with mask feedback.
        curriculum_steps: steps over which scene complexity ramps from 0 (1-4 objects) to 1 (up to 12).
        seed: seed of the training image stream and of model init.
        eval_every, ckpt_every: steps between held-out evaluations / local checkpoints.
        eval_images: held-out natural images (seed EVAL_SEED) evaluated each time.
        render_sides: longest sides (pixels) the training images are rendered at, drawn uniformly per image, then
            resized to the model's input as any frame is (SAM's resize-longest-side, anti-aliased). Rendering only
            at the input size (128) left the model unprepared for camera frames: at 640x480 the same scene
            statistics give finer textures and smaller fragments after the resize (held-out point mIoU 0.49 at
            128x96 vs 0.43 at 640x480 on the same seeds, step 7500). Empty (the default): the model's input side
            and each of DEFAULT_RENDER_SIDES above it, so the sides follow the registry's `image_size`.
        select_on: held-out metric whose improvement replaces the shipped weights (`camera_point_miou`: rendered
            at 640x480 and resized, as bench_sam_tiny.py measures; `point_miou`: rendered at the input size).
    """

    model: str = "sam-tiny"
    steps: int = 12000
    batch_images: int = 8
    prompts_per_image: int = 8
    lr: float = 4e-4
    weight_decay: float = 0.01
    warmup: int = 300
    min_lr_ratio: float = 0.05
    iou_loss_weight: float = 10.0
    iou_trunk_grad: float = 0.1
    correction_prob: float = 0.5
    curriculum_steps: int = 2000
    seed: int = 0
    eval_every: int = 500
    ckpt_every: int = 100
    eval_images: int = 48
    render_sides: tuple[int, ...] = ()
    select_on: str = "camera_point_miou"

    def __post_init__(self) -> None:
        model_spec(self.model)
        for f in ("steps", "batch_images", "eval_every", "ckpt_every", "eval_images"):
            if getattr(self, f) < 1:
                raise ValueError(f"PretrainConfig.{f} must be >= 1, got {getattr(self, f)}")
        if self.prompts_per_image < 2 or self.prompts_per_image % 2:
            raise ValueError("PretrainConfig.prompts_per_image must be an even number >= 2")
        if not 0 < self.lr < 1:
            raise ValueError("PretrainConfig.lr must be in (0, 1)")
        if self.warmup < 0:
            raise ValueError(f"PretrainConfig.warmup must be >= 0, got {self.warmup}")
        if not 0 <= self.correction_prob <= 1:
            raise ValueError("PretrainConfig.correction_prob must be in [0, 1]")
        size = model_spec(self.model).image_size
        self.render_sides = tuple(int(v) for v in self.render_sides) or default_render_sides(size)
        if min(self.render_sides) < size:
            raise ValueError(f"PretrainConfig.render_sides must each be >= the model's input size ({size}), "
                             f"got {self.render_sides} (leave it empty for the input side and "
                             f"{' / '.join(map(str, DEFAULT_RENDER_SIDES))} above it)")
        if self.select_on not in SELECT_KEYS:
            raise ValueError(f"PretrainConfig.select_on must be one of {SELECT_KEYS}, got {self.select_on!r}")

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1)

    @classmethod
    def from_json(cls, text: str) -> "PretrainConfig":
        d = json.loads(text)
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})


def default_render_sides(image_size: int) -> tuple[int, ...]:
    """Render sides (pixels, ascending) for a model input of `image_size` px: the input and the DEFAULT_RENDER_SIDES
    above it."""
    return (image_size, *(s for s in DEFAULT_RENDER_SIDES if s > image_size))


def lr_at(step: int, cfg: PretrainConfig, *, warmup_from: int = 0) -> float:
    """Warmup (from `warmup_from`, the step this stage started at) then cosine decay from there to
    `min_lr_ratio * lr` at `cfg.steps`."""
    w = step - warmup_from
    if w < cfg.warmup:
        return cfg.lr * (w + 1) / cfg.warmup
    t = min(w / max(cfg.steps - warmup_from, 1), 1.0)
    return cfg.lr * (cfg.min_lr_ratio + (1 - cfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * t)))


# ----------------------------------------------------------------------------------------------------------
# data
# ----------------------------------------------------------------------------------------------------------
def _sizes(side: int, rng: np.random.Generator) -> tuple[int, int]:
    """A random (width, height) with the longest side = `side` (square, 4:3, 3:4, 16:9)."""
    r = rng.choice([1.0, 0.75, 0.75, 0.5625])
    short = int(round(side * r))
    return (side, short) if rng.random() < 0.7 else (short, side)


def farthest_interior_point(mask: np.ndarray) -> np.ndarray:
    """The pixel (x, y) of `mask` farthest from its boundary (distance transform argmax), float[2]."""
    dt = ndimage.distance_transform_edt(np.pad(mask, 1))[1:-1, 1:-1]
    y, x = np.unravel_index(int(np.argmax(dt)), dt.shape)
    return np.array([x, y], np.float64)


def input_masks(instances: np.ndarray, ids: np.ndarray, resized_hw: tuple[int, int], image_size: int
                ) -> tuple[np.ndarray, np.ndarray]:
    """Instance masks at the model input: each instance's coverage area-resized to `resized_hw`, kept where it
    covers at least half a pixel, placed top-left in a padded `image_size` square.

    instances int32[H,W] (0 = background); ids int[N]. Returns (bool[M,S,S], kept ids int[M]) without the
    instances that vanish at input resolution (a prompt on them would be ill-posed).
    """
    h, w = resized_hw
    out, kept = [], []
    for k in ids:
        m = (instances == k).astype(np.float32)
        if m.shape != (h, w):
            m = cv2.resize(m, (w, h), interpolation=cv2.INTER_AREA)
        m = m >= 0.5
        if m.any():
            full = np.zeros((image_size, image_size), bool)
            full[:h, :w] = m
            out.append(full)
            kept.append(k)
    if not out:
        return np.zeros((0, image_size, image_size), bool), np.zeros(0, np.int64)
    return np.stack(out), np.asarray(kept)


def make_sample(rng: np.random.Generator, image_size: int, prompts: int, complexity: float,
                *, deterministic: bool = False, render_sides: tuple[int, ...] | None = None,
                render_wh: tuple[int, int] | None = None) -> dict[str, torch.Tensor]:
    """One training (or evaluation) image with `prompts` target masks and their point/box prompts.

    The image is rendered at `render_wh` (width, height) if given, else (training) at a random aspect ratio
    whose longest side is drawn from `render_sides` (default: the input size), else (deterministic) at 4:3 of
    the input size; then resized to the input like any frame. Renders at the input size are 2x supersampled;
    larger ones are rendered directly (the resize anti-aliases them).

    Returns tensors: image float[3,S,S] normalised; masks bool[P,S,S] in the padded input frame;
    points float[P,2] (x, y) input pixels; boxes float[P,4] XYXY input pixels; valid bool[P].
    """
    n_lo = 1 + int(round(3 * complexity))
    if render_wh is not None:
        w, h = render_wh
    elif deterministic:
        w, h = image_size, int(image_size * 0.75)
    else:
        side = int(rng.choice(render_sides)) if render_sides else image_size
        w, h = _sizes(side, rng)
    cfg = NaturalConfig(min_objects=1 if complexity < 0.5 else 2,
                        max_objects=max(n_lo, 4 + int(round(8 * complexity))),
                        supersample=2 if max(w, h) <= image_size else 1)
    frame = render_natural(rng, width=w, height=h, complexity=complexity, config=cfg)
    x, geo = prepare_image(frame.rgb, image_size)
    all_masks, ids = input_masks(frame.instances, frame.instance_ids, geo.resized_hw, image_size)
    S = image_size
    masks = np.zeros((prompts, S, S), bool)
    points = np.zeros((prompts, 2), np.float32)
    boxes = np.zeros((prompts, 4), np.float32)
    valid = np.zeros(prompts, bool)
    if len(ids):
        chosen = np.arange(prompts) % len(ids) if deterministic else rng.integers(len(ids), size=prompts)
        for p, j_inst in enumerate(chosen):
            m = all_masks[j_inst]
            ys, xs = np.nonzero(m)
            masks[p], valid[p] = m, True
            if deterministic:
                points[p] = farthest_interior_point(m)
            else:
                j = int(rng.integers(len(xs)))
                points[p] = (xs[j], ys[j])
            x0, y0, x1, y1 = xs.min(), ys.min(), xs.max(), ys.max()
            if not deterministic:  # SAM-style box noise: ~10% of the side, at most 20 px at 1024 -> scaled
                bw, bh = x1 - x0 + 1, y1 - y0 + 1
                cap = 20 * S / 1024
                noise = rng.normal(0, 0.1, 4) * np.array([bw, bh, bw, bh])
                noise = np.clip(noise, -cap * 4, cap * 4)
                x0, y0, x1, y1 = np.array([x0, y0, x1, y1]) + noise
            boxes[p] = np.clip([x0, y0, x1, y1], 0, S - 1)
    return {"image": x, "masks": torch.from_numpy(masks), "points": torch.from_numpy(points),
            "boxes": torch.from_numpy(boxes), "valid": torch.from_numpy(valid)}


class NaturalStream(torch.utils.data.IterableDataset):
    """Endless stream of training batches generated on the fly (run it in a DataLoader worker)."""

    def __init__(self, cfg: PretrainConfig, start_step: int, *, stage_from: int = 0) -> None:
        super().__init__()
        self.cfg, self.start_step, self.stage_from = cfg, start_step, stage_from
        self.image_size = model_spec(cfg.model).image_size

    def __iter__(self):
        step = self.start_step
        while True:
            rng = np.random.default_rng([self.cfg.seed, step])
            c = min(1.0, (step - self.stage_from) / max(self.cfg.curriculum_steps, 1))
            samples = [make_sample(rng, self.image_size, self.cfg.prompts_per_image, c,
                                   render_sides=self.cfg.render_sides) for _ in range(self.cfg.batch_images)]
            yield step, {k: torch.stack([s[k] for s in samples]) for k in samples[0]}
            step += 1


# ----------------------------------------------------------------------------------------------------------
# losses
# ----------------------------------------------------------------------------------------------------------
def _mask_losses(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-mask BCE + dice. logits float[..., S, S] at input resolution, target bool[..., S, S] -> float[...]."""
    t = target.float()
    bce = F.binary_cross_entropy_with_logits(logits, t, reduction="none").mean(dim=(-1, -2))
    p = logits.sigmoid()
    inter = (p * t).sum(dim=(-1, -2))
    dice = 1 - (2 * inter + 1) / (p.sum(dim=(-1, -2)) + t.sum(dim=(-1, -2)) + 1)
    return bce + dice


def _hard_iou(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    pred = logits > 0
    inter = (pred & target).sum(dim=(-1, -2)).float()
    union = (pred | target).sum(dim=(-1, -2)).float()
    return torch.where(union > 0, inter / union.clamp(min=1), torch.ones_like(inter))


def _up(low: torch.Tensor, S: int) -> torch.Tensor:
    lead = low.shape[:-2]
    return F.interpolate(low.reshape(-1, 1, *low.shape[-2:]), size=(S, S), mode="bilinear",
                         align_corners=False).reshape(*lead, S, S)


def _decode(model, emb, *, points=None, labels=None, boxes=None, masks=None, multimask: bool):
    out = model(image_embeddings=emb, input_points=points, input_labels=labels, input_boxes=boxes,
                input_masks=masks, multimask_output=multimask)
    return out.pred_masks, out.iou_scores


def correction_points(logits: torch.Tensor, target: torch.Tensor, rng: np.random.Generator):
    """One corrective click per mask from its larger error region: float[N,2] (x, y), labels long[N]."""
    pred = (logits > 0).cpu().numpy()
    tgt = target.cpu().numpy()
    pts = np.zeros((len(pred), 2), np.float32)
    lab = np.ones(len(pred), np.int64)
    for i in range(len(pred)):
        fn, fp = tgt[i] & ~pred[i], pred[i] & ~tgt[i]
        region, lab[i] = (fn, 1) if fn.sum() >= fp.sum() else (fp, 0)
        if region.sum() == 0:
            region, lab[i] = tgt[i], 1
        dt = ndimage.distance_transform_edt(np.pad(region, 1))[1:-1, 1:-1]
        ys, xs = np.nonzero(dt >= max(dt.max() * 0.5, 1e-6))  # well inside the error region
        j = int(rng.integers(len(xs))) if len(xs) else 0
        pts[i] = (xs[j], ys[j]) if len(xs) else (0, 0)
    return torch.from_numpy(pts), torch.from_numpy(lab)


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

    def __init__(self, model, factor: float) -> None:
        self.head, self.factor, self.handle = model.mask_decoder.iou_prediction_head, factor, None

    def __enter__(self) -> "iou_head_grad_scale":
        if self.factor != 1.0:
            self.handle = self.head.register_forward_pre_hook(
                lambda _m, args: (_ScaleGrad.apply(args[0], self.factor), *args[1:]))
        return self

    def __exit__(self, *exc) -> None:
        if self.handle is not None:
            self.handle.remove()


def training_loss(model, batch: dict[str, torch.Tensor], cfg: PretrainConfig, rng: np.random.Generator
                  ) -> tuple[torch.Tensor, dict[str, float]]:
    """SAM-style loss of one batch: points (3-mask min-loss), boxes, IoU head, optional correction round."""
    with iou_head_grad_scale(model, cfg.iou_trunk_grad):
        return _training_loss(model, batch, cfg, rng)


def _training_loss(model, batch: dict[str, torch.Tensor], cfg: PretrainConfig, rng: np.random.Generator
                   ) -> tuple[torch.Tensor, dict[str, float]]:
    S = batch["image"].shape[-1]
    B, P = batch["points"].shape[:2]
    h = P // 2
    valid = batch["valid"]
    emb = model.vision_encoder(pixel_values=batch["image"])[0]  # get_image_embeddings is no_grad in transformers 5
    # round 1a: single positive points, three masks, min-loss
    pts = batch["points"][:, :h, None, :]
    lm_p, iou_p = _decode(model, emb, points=pts, labels=torch.ones(B, h, 1, dtype=torch.long), multimask=True)
    up_p = _up(lm_p, S)
    tgt_p = batch["masks"][:, :h, None].expand_as(up_p)
    l_p = _mask_losses(up_p, tgt_p)  # [B,h,3]
    best = l_p.argmin(-1)
    loss_pts = l_p.gather(-1, best[..., None])[..., 0]
    iou_true_p = _hard_iou(up_p.detach(), tgt_p)
    # round 1b: boxes, one mask
    lm_b, iou_b = _decode(model, emb, boxes=batch["boxes"][:, h:], multimask=False)
    up_b = _up(lm_b, S)
    tgt_b = batch["masks"][:, h:, None]
    loss_box = _mask_losses(up_b, tgt_b)[..., 0]
    iou_true_b = _hard_iou(up_b.detach(), tgt_b)
    iou_loss = torch.cat([((iou_p - iou_true_p) ** 2).mean(-1), ((iou_b - iou_true_b) ** 2)[..., 0]], 1)
    mask_loss = torch.cat([loss_pts, loss_box], 1)
    v = valid.float()
    total = ((mask_loss + cfg.iou_loss_weight * iou_loss) * v).sum() / v.sum().clamp(min=1)
    stats = {"loss_points": float((loss_pts.detach() * v[:, :h]).sum() / v[:, :h].sum().clamp(min=1)),
             "loss_boxes": float((loss_box.detach() * v[:, h:]).sum() / v[:, h:].sum().clamp(min=1)),
             "iou_points": float((iou_true_p.max(-1).values * v[:, :h]).sum() / v[:, :h].sum().clamp(min=1))}
    if rng.random() < cfg.correction_prob:
        # round 2: one corrective click, previous low-res logits fed back; prompts flattened into the batch
        prev_low = torch.cat([lm_p.gather(2, best[..., None, None, None].expand(-1, -1, 1, *lm_p.shape[-2:])),
                              lm_b], 1).detach()  # [B,P,1,h,w]
        prev_up = torch.cat([up_p.gather(2, best[..., None, None, None].expand(-1, -1, 1, S, S)), up_b], 1)
        cpts, clab = correction_points(prev_up.detach().reshape(B * P, S, S), batch["masks"].reshape(B * P, S, S), rng)
        emb_r = emb.repeat_interleave(P, 0)
        masks_in = prev_low.reshape(B * P, 1, *prev_low.shape[-2:])
        first = torch.cat([batch["points"][:, :h], torch.zeros(B, P - h, 2)], 1).reshape(B * P, 1, 2)
        is_pt = torch.zeros(B, P, dtype=torch.bool)
        is_pt[:, :h] = True
        is_pt = is_pt.reshape(-1)
        cp = cpts.reshape(B * P, 1, 2)
        losses = []
        ip = is_pt.nonzero()[:, 0]
        lm, _ = _decode(model, emb_r[ip], points=torch.cat([first[ip], cp[ip]], 1)[:, None],
                        labels=torch.stack([torch.ones(len(ip), dtype=torch.long), clab[ip]], 1)[:, None],
                        masks=masks_in[ip], multimask=False)
        losses.append(_mask_losses(_up(lm, S)[:, 0, 0], batch["masks"].reshape(B * P, S, S)[ip]))
        ib = (~is_pt).nonzero()[:, 0]
        lm, _ = _decode(model, emb_r[ib], points=cp[ib][:, None], labels=clab[ib][:, None, None],
                        boxes=batch["boxes"].reshape(B * P, 1, 4)[ib], masks=masks_in[ib], multimask=False)
        losses.append(_mask_losses(_up(lm, S)[:, 0, 0], batch["masks"].reshape(B * P, S, S)[ib]))
        l2 = torch.zeros(B * P)
        l2[ip], l2[ib] = losses[0], losses[1]
        vv = valid.reshape(-1).float()
        corr = (l2 * vv).sum() / vv.sum().clamp(min=1)
        total = total + corr
        stats["loss_correction"] = float(corr.detach())
    stats["loss"] = float(total.detach())
    return total, stats


# ----------------------------------------------------------------------------------------------------------
# evaluation
# ----------------------------------------------------------------------------------------------------------
@torch.no_grad()
def evaluate_natural(model, *, n_images: int = 48, seed: int = EVAL_SEED, prompts: int = 4,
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
        lm, iou = _decode(model, emb, points=s["points"][None, :, None], labels=torch.ones(1, prompts, 1, dtype=torch.long),
                          multimask=True)
        up = _up(lm, S)[0]
        tg = s["masks"][:, None].expand_as(up)
        ious = _hard_iou(up, tg)  # [P,3]
        pick = iou[0].argmax(-1)
        res["point"] += ious.gather(-1, pick[:, None])[:, 0][v].tolist()
        res["point_best3"] += ious.max(-1).values[v].tolist()
        lm, _ = _decode(model, emb, boxes=s["boxes"][None], multimask=False)
        box_logits = _up(lm, S)[0, :, 0]
        res["box"] += _hard_iou(box_logits, s["masks"])[v].tolist()
        overlap += _prompt_overlap(box_logits > 0, s["masks"], v)
    model.train()
    out = {f"{k}_miou": float(np.mean(v)) for k, v in res.items()} | {"n_masks": len(res["point"])}
    return out | {"prompt_overlap": float(np.mean(overlap)) if overlap else float("nan")}


def evaluate_heldout(model, *, n_images: int = 48) -> dict[str, float]:
    """Both held-out protocols: images rendered at the input size (`point_miou`, `box_miou`, ...) and camera
    frames rendered at 640x480 then resized, as bench_sam_tiny.py feeds them (`camera_point_miou`, ...)."""
    m = evaluate_natural(model, n_images=n_images)
    cam = evaluate_natural(model, n_images=n_images, seed=CAMERA_EVAL_SEED, render_wh=CAMERA_WH)
    return m | {f"camera_{k}": v for k, v in cam.items()}


def _prompt_overlap(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> list[float]:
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


# ----------------------------------------------------------------------------------------------------------
# loop
# ----------------------------------------------------------------------------------------------------------
def broken_fourier(model) -> bool:
    """Whether `model`'s prompt Fourier matrix is transformers' std = hidden/2 init instead of Meta's std 1.

    Weights pretrained before that was fixed (up to step 2500 of the first stretch) carry it: their decoder
    cannot localise prompts, but their image encoder is a useful start.
    """
    pe = model.shared_image_embedding.positional_embedding
    return float(pe.detach().float().std()) > 10 * FOURIER_SCALE


def restart_prompt_side(model, cfg: PretrainConfig):
    """A fresh `cfg.model` whose image encoder is copied from `model` (prompt encoder, decoder, Fourier matrix new)."""
    fresh = build_model(cfg.model).train()
    fresh.vision_encoder.load_state_dict(model.vision_encoder.state_dict())
    return fresh


def merge_curves(run: list[dict[str, Any]], shipped: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The learning curve of a resumed run: its checkpoint's evaluations, with the shipped card's fields winning
    where both hold the same step (the card is the published record and may have been corrected, e.g. a stage
    label), in step order. A step may hold several evaluations (e.g. before and after a change of input size);
    the k-th at a step in the run matches the k-th at that step in the card."""
    by_step: dict[tuple[int, int], dict[str, Any]] = {}
    seen: dict[int, int] = {}
    for c in shipped:
        if isinstance(c, dict) and "step" in c:
            k = seen[c["step"]] = seen.get(c["step"], -1) + 1
            by_step[(c["step"], k)] = c
    out, seen = [], {}
    for c in run:
        if isinstance(c, dict) and "step" in c:
            k = seen[c["step"]] = seen.get(c["step"], -1) + 1
            out.append(dict(c, **by_step.get((c["step"], k), {})))
    return out


def save_checkpoint(obj: dict[str, Any], path: Path) -> None:
    """Write a pretraining checkpoint (weights, optimizer, step, curve, config) atomically: never half a file."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write_bytes(path, buf.getvalue())


def pretrain(cfg: PretrainConfig, *, workspace: Path, max_steps: int | None = None,
             max_minutes: float | None = None, threads: int | None = None, progress: bool = True,
             weights_root: Path | None = None, rewarm: bool = False) -> dict[str, Any]:
    """Run (or resume) pretraining until `cfg.steps`, `max_steps` more steps, or `max_minutes` elapse.

    Args:
        cfg: the recipe.
        workspace: where the full checkpoint and the loss log go (<workspace>/pretrain/<model>/).
        max_steps, max_minutes: stop earlier (a later call resumes).
        threads: torch threads of this process.
        progress: show a tqdm bar.
        weights_root: folder of the shipped weights and card (default: the repo's backend/models/weights).
        rewarm: start a new learning-rate cycle at the resumed step (warmup to `cfg.lr`, cosine to `cfg.steps`),
            keeping the weights, the optimizer state and the scene curriculum; the cycle's start is saved in the
            checkpoint, so a later resume (without `rewarm`) continues the same cycle.
    """
    if threads:
        torch.set_num_threads(threads)
    run_dir = Path(workspace) / "pretrain" / cfg.model
    ckpt_path = run_dir / "checkpoint.pt"
    log_path = run_dir / "log.jsonl"
    torch.manual_seed(cfg.seed)
    model = build_model(cfg.model).train()
    card = embedded_metrics(cfg.model, root=weights_root) or {}
    step, warmup_from, lr_from = 0, 0, 0
    key = cfg.select_on
    best = (card.get("metrics") or {}).get(key)
    curve = card.get("curve", [])
    ck = torch.load(ckpt_path, map_location="cpu", weights_only=True) if ckpt_path.exists() else None
    if ck is not None:
        pe, want = ck["model"].get("vision_encoder.pos_embed"), model.vision_encoder.pos_embed
        if pe is not None and tuple(pe.shape) != tuple(want.shape):
            raise ValueError(f"{ckpt_path} was trained at {pe.shape[1] * model.repsam_spec.patch} px input, the registry's "
                             f"{cfg.model} takes {model.repsam_spec.image_size} px: run `python scripts/resize_embedded.py "
                             f"--workspace {workspace}` to interpolate it (and the shipped weights), then resume")
        model.load_state_dict(ck["model"])
        if broken_fourier(model):
            old = ckpt_path.with_name("checkpoint-broken-fourier.pt")
            ckpt_path.replace(old)
            print(f"[pretrain] {ckpt_path} carries the std-64 prompt Fourier matrix; moved to {old}")
            ck, model = None, build_model(cfg.model).train()
    if ck is not None:
        step, warmup_from = int(ck["step"]), int(ck.get("warmup_from", 0))
        lr_from = int(ck.get("lr_from", warmup_from))
        if isinstance(ck.get("curve"), list):
            curve = merge_curves(ck["curve"], curve)
        print(f"[pretrain] resumed from {ckpt_path} at step {step}")
    elif weights_path(cfg.model, root=weights_root).exists() and card.get("step"):
        load_state_into(model, weights_path(cfg.model, root=weights_root))
        step = warmup_from = lr_from = int(card["step"])
        print(f"[pretrain] starting from the shipped weights at step {step} (fresh optimizer, re-warmup)")
        if broken_fourier(model):
            model = restart_prompt_side(model, cfg)
            best, curve = -1.0, [dict(c, stage=FOURIER_BUG_STAGE) for c in curve]
            print("[pretrain] the shipped weights carry transformers' std-64 prompt Fourier matrix: keeping their "
                  "image encoder, re-initialising prompt encoder and mask decoder, restarting the curriculum")
    if best is None:  # the shipped card predates this metric: measure the shipped weights, so only a better model replaces them
        best = -1.0
        if weights_path(cfg.model, root=weights_root).exists():
            shipped = load_state_into(build_model(cfg.model), weights_path(cfg.model, root=weights_root))
            best = evaluate_heldout(shipped.eval(), n_images=cfg.eval_images)[key]
            print(f"[pretrain] shipped weights: held-out {key} {best:.3f} (the bar a new best must clear)")
            del shipped
    if rewarm:
        if step >= cfg.steps:
            raise ValueError(f"rewarm at step {step} needs a schedule that ends later: pass --steps > {step}")
        lr_from = step
        print(f"[pretrain] new learning-rate cycle from step {step}: warmup to {cfg.lr:g}, cosine to step {cfg.steps}")
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=cfg.lr,
                            weight_decay=cfg.weight_decay)
    if ck is not None:
        opt.load_state_dict(ck["optimizer"])
    if curve and not isinstance(curve[0], dict):
        curve = []
    stream = NaturalStream(cfg, step, stage_from=warmup_from)
    loader = torch.utils.data.DataLoader(stream, batch_size=None, num_workers=1, prefetch_factor=4,
                                         persistent_workers=False)
    rng = np.random.default_rng([cfg.seed, 7, step])
    t0 = time.time()
    end = cfg.steps if max_steps is None else min(cfg.steps, step + max_steps)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=end, initial=step, desc="pretrain sam-tiny", dynamic_ncols=True)
    run_dir.mkdir(parents=True, exist_ok=True)
    ema: dict[str, float] = {}
    it = iter(loader)
    while step < end:
        if max_minutes is not None and (time.time() - t0) / 60 > max_minutes:
            break
        s_step, batch = next(it)
        lr = lr_at(step, cfg, warmup_from=lr_from)
        for g in opt.param_groups:
            g["lr"] = lr
        loss, stats = training_loss(model, batch, cfg, rng)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        step += 1
        for k, v in stats.items():
            ema[k] = v if k not in ema else 0.98 * ema[k] + 0.02 * v
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{ema['loss']:.3f}", iou=f"{ema['iou_points']:.3f}", lr=f"{lr:.1e}")
        if step % 20 == 0:
            with open(log_path, "a") as f:
                f.write(json.dumps({"step": step, "lr": lr, "time": time.time(), **{k: round(v, 5) for k, v in ema.items()}}) + "\n")
        evaluated = step % cfg.eval_every == 0 or step == end
        if evaluated:
            m = evaluate_heldout(model, n_images=cfg.eval_images)
            curve.append({"step": step, "stage": curve_stage(cfg), "lr": lr, "input_px": model.repsam_spec.image_size, **m})
            print(f"\n[pretrain] step {step}: held-out point mIoU {m['point_miou']:.3f} "
                  f"(best of 3 {m['point_best3_miou']:.3f}), box mIoU {m['box_miou']:.3f}; camera 640x480: point "
                  f"{m['camera_point_miou']:.3f}, box {m['camera_box_miou']:.3f}")
            if m[key] > best:
                best = m[key]
                carried = {k: card[k] for k in CARRIED_CARD_KEYS if k in card}  # history the run does not re-measure
                save_embedded(model, carried | {"model": cfg.model, "step": step, "config": asdict(cfg), "metrics": m,
                                      "curve": curve, "selected_on": key, "lr_cycle_from": lr_from,
                                      "eval": {"seed": EVAL_SEED, "images": cfg.eval_images,
                                               "resolution": model.repsam_spec.image_size,
                                               "camera_seed": CAMERA_EVAL_SEED, "camera_wh": list(CAMERA_WH)}},
                              root=weights_root)
                print(f"[pretrain] new best: weights written to {weights_path(cfg.model, root=weights_root)}")
            elif weights_path(cfg.model, root=weights_root).exists():
                record_not_kept(cfg.model, curve[-1] | {"lr_cycle_from": lr_from, "lr_cycle_to": cfg.steps,
                                                        "peak_lr": cfg.lr, "warmup": cfg.warmup}, root=weights_root)
        if step % cfg.ckpt_every == 0 or evaluated or step == end:
            save_checkpoint({"model": model.state_dict(), "optimizer": opt.state_dict(), "step": step,
                                "warmup_from": warmup_from, "lr_from": lr_from, "curve": curve,
                                "config": asdict(cfg)}, ckpt_path)
    if bar is not None:
        bar.close()
    return {"step": step, "best": {key: best}, "curve": curve}


def record_not_kept(name: str, entry: dict[str, Any], *, root: Path | None = None) -> None:
    """Append a held-out evaluation that did not beat the shipped weights to their card's `not_kept` list.

    The card's `curve` holds the evaluations of the run up to the shipped step; without this, evaluations after
    it (a cycle that scored lower) would leave no trace in the repository. A later new best replaces the card
    (its curve then includes them). Written atomically; the weights are untouched.
    """
    card = embedded_metrics(name, root=root) or {}
    kept = [e for e in card.get("not_kept", []) if e.get("step") != entry.get("step")]
    atomic_write_json(card_path(name, root=root), card | {"not_kept": kept + [entry]})


def checkpoint_schedule(ckpt_path: Path) -> dict[str, Any]:
    """`steps`, `lr` and `warmup` of the schedule a local checkpoint was written under ({} without a readable one)."""
    if not Path(ckpt_path).exists():
        return {}
    try:
        ck = torch.load(ckpt_path, map_location="cpu", weights_only=True)
    except Exception as e:  # a damaged checkpoint is reported where pretrain() loads it
        print(f"[pretrain] could not read the schedule of {ckpt_path}: {e}")
        return {}
    conf = ck.get("config") or {}
    return {k: conf[k] for k in ("steps", "lr", "warmup") if k in conf}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workspace", type=Path, default=Path("sessions"), help="where checkpoints and logs go")
    ap.add_argument("--steps", type=int, default=None, help="total steps of the schedule (default: the local checkpoint's, else 12000)")
    ap.add_argument("--max-steps", type=int, default=None, help="stop after this many more steps")
    ap.add_argument("--max-minutes", type=float, default=None, help="stop after this many minutes")
    ap.add_argument("--eval-every", type=int, default=None)
    ap.add_argument("--threads", type=int, default=None, help="torch threads for the training process")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--lr", type=float, default=None, help="peak learning rate (default 4e-4)")
    ap.add_argument("--warmup", type=int, default=None, help="linear warmup steps of the cycle (default 300)")
    ap.add_argument("--rewarm", action="store_true",
                    help="start a new warmup + cosine cycle at the resumed step, up to --steps (which must be later)")
    a = ap.parse_args(argv)
    base = PretrainConfig()
    saved = checkpoint_schedule(a.workspace / "pretrain" / base.model / "checkpoint.pt")
    try:  # replace() re-runs __post_init__, so the options get the config's own validation
        cfg = replace(base, steps=a.steps or saved.get("steps", base.steps),  # a resume keeps its schedule
                      lr=a.lr or saved.get("lr", base.lr),
                      warmup=a.warmup if a.warmup is not None else saved.get("warmup", base.warmup),
                      eval_every=a.eval_every or base.eval_every)
    except ValueError as e:
        ap.error(str(e))
    out = pretrain(cfg, workspace=a.workspace, max_steps=a.max_steps, max_minutes=a.max_minutes,
                   threads=a.threads, progress=not a.no_progress, rewarm=a.rewarm)
    print(json.dumps({k: v for k, v in out.items() if k != "curve"}))


if __name__ == "__main__":
    main()

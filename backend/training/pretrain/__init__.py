"""Pretrain the embedded `sam-tiny` on the synthetic natural source domain, SAM-style, resumably.

    python -m backend.training.pretrain [--steps N] [--workspace sessions] [--eval-every 500] [--rewarm --lr 3e-4 --warmup 50]

Recipe (what made a small SAM learn on 2 CPU cores): a 3-conv stem, many prompts per image decoded through one
image embedding (half single points with the 3-mask min-loss, half boxes), an IoU-head loss weighted 10, one
corrective-click round fed back with the previous mask logits, a curriculum from 1-4 objects to cluttered
scenes, AdamW with warmup + cosine, and data generated on the fly in a worker process, rendered at sizes from the
input's up to camera frames (640 px) and resized to the input like any frame.

One module per concern: `config` (the recipe), `stream` (the data), `loss` (the shared `prompted_loss` on a plain
SamModel), `evaluate` (held-out protocols), `card` (the shipped weights' card), `loop` (the loop and the CLI). The
learning-rate schedule, the loss and the checkpoint files are fine-tuning's own (`backend.training.schedule`,
`prompt_loss`, `checkpoint`).

A run can be cut off at any moment: a full checkpoint (weights, optimizer, step) is written atomically to the
workspace every `ckpt_every` steps and the run resumes from it; without one it starts from the weights shipped in
the repo (`backend/models/weights/sam-tiny.safetensors`, whose card records the step) with a fresh optimizer.
Whenever the held-out metric `select_on` improves (default: point mIoU on 640x480 renders, the protocol of
bench/bench_sam_tiny.py), the shipped weights and their card are replaced; an evaluation that does not beat them is
appended to the card's `not_kept` list, so a cycle that lost still leaves its numbers in the repository.
"""

from backend.training.pretrain.card import curve_stage, merge_curves, record_not_kept
from backend.training.pretrain.config import DEFAULT_RENDER_SIDES, PretrainConfig, default_render_sides
from backend.training.pretrain.evaluate import evaluate_heldout, evaluate_natural
from backend.training.pretrain.loop import checkpoint_schedule, main, pretrain
from backend.training.pretrain.loss import iou_head_grad_scale, training_loss
from backend.training.pretrain.stream import NaturalStream, input_masks, make_sample

__all__ = ["PretrainConfig", "DEFAULT_RENDER_SIDES", "default_render_sides", "pretrain", "checkpoint_schedule", "main",
           "training_loss", "iou_head_grad_scale", "evaluate_natural", "evaluate_heldout", "make_sample",
           "input_masks", "NaturalStream", "curve_stage", "merge_curves", "record_not_kept"]

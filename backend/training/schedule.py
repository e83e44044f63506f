"""The learning-rate schedule of fine-tuning and pretraining: linear warmup, then cosine decay to a floor (pure)."""

from __future__ import annotations

import math

__all__ = ["lr_at"]


def lr_at(step: int, *, lr: float, warmup: int, total: int, min_lr_ratio: float, start: int = 0) -> float:
    """The learning rate at optimisation `step` (0-based) of a cycle that begins at step `start`.

    Linear warmup over `warmup` steps from `start` (to `lr` at step start + warmup - 1), then cosine decay to
    `min_lr_ratio * lr` at step `total`, constant after it. A fine-tuning run is one cycle from 0; a pretraining run
    that re-warms starts a new cycle at the step it resumed from.
    """
    w = step - start
    if w < warmup:
        return lr * (w + 1) / warmup
    t = min((w - warmup) / max(total - start - warmup, 1), 1.0)
    return lr * (min_lr_ratio + (1 - min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * t)))

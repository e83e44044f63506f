"""What a prompt decodes to: `MaskPrediction` (numpy only, so the studio can type against it without torch)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

__all__ = ["MaskPrediction"]


@dataclass(frozen=True, eq=False)
class MaskPrediction:
    """The masks SAM proposes for one prompt.

    Args:
        masks: bool[K, H, W] at the image's full resolution (K = 3 with multimask, else 1), upscaled from the
            low-res logits by the predictor's `refine` filter, or bilinearly.
        scores: float32[K], the IoU head's predicted IoU of each mask.
        low_res_logits: float32[K, h, w] mask logits in the model's low-res padded frame (h = w = 4x the
            embedding grid); feed one back as `Prompt.mask_input` to refine.
        timings: embed_ms (set_image time, ms), decode_ms (this prompt, ms), cache_hit (embedding came from cache).
        upscale: how `masks` came from the logits: "guided" (the colour-guided filter) or "bilinear" (SAM's).
        metrics: one entry per candidate, {"iou", "boundary_f1", "instance_id"} against the ground-truth
            instance it overlaps most (None per entry when the frame has no labels); None when not asked for
            (`Engine.segment(..., score=True)` fills it).
    """

    masks: np.ndarray
    scores: np.ndarray
    low_res_logits: np.ndarray
    timings: dict[str, Any]
    upscale: str = "bilinear"
    metrics: tuple[dict[str, Any] | None, ...] | None = None

    @property
    def k(self) -> int:
        """Number of candidate masks."""
        return int(self.masks.shape[0])

    @property
    def best(self) -> int:
        """Index of the mask with the highest predicted IoU (the one place the best of K is picked)."""
        return int(np.argmax(self.scores)) if self.scores.size else 0

    @property
    def best_mask(self) -> np.ndarray:
        """bool[H, W], the highest-scoring mask."""
        return self.masks[self.best]

    @property
    def ranked(self) -> tuple[int, ...]:
        """Candidate indices, highest predicted IoU first (ties keep SAM's order)."""
        return tuple(int(i) for i in np.argsort(-np.asarray(self.scores, np.float64), kind="stable"))

    def candidate(self, rank: int) -> int:
        """Index of the `rank`-th best candidate (0 = `best`), wrapping around K."""
        order = self.ranked
        return order[rank % len(order)] if order else 0

    def only(self, index: int) -> "MaskPrediction":
        """This prediction reduced to candidate `index` (K = 1)."""
        i = int(index)
        return replace(self, masks=self.masks[i:i + 1], scores=self.scores[i:i + 1],
                       low_res_logits=self.low_res_logits[i:i + 1],
                       metrics=None if self.metrics is None else self.metrics[i:i + 1])

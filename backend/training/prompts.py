"""Prompt sampling: random training prompts (points, jittered boxes, corrective clicks) and the deterministic
evaluation prompts (interior point farthest from the boundary, tight box).

Coordinates are pixels (x, y) of the mask's own frame; boxes are XYXY. Pure numpy apart from the corrective
clicks, which take torch logits.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy import ndimage

from backend.errors import PromptError
from backend.models.prompt import farthest_interior_point

__all__ = ["tight_box", "random_point", "jittered_box", "eval_prompts", "sample_prompts", "corrective_points",
           "farthest_interior_point"]


def tight_box(mask: np.ndarray) -> np.ndarray:
    """The tight XYXY box float[4] of a non-empty bool[H, W] mask (pixel centres of the extreme pixels)."""
    ys, xs = np.nonzero(mask)
    if not len(xs):
        raise PromptError("tight_box: the mask is empty; there is no object to prompt")
    return np.array([xs.min(), ys.min(), xs.max(), ys.max()], np.float64)


def random_point(mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A uniformly random pixel (x, y) float[2] of a non-empty bool[H, W] mask."""
    ys, xs = np.nonzero(mask)
    if not len(xs):
        raise PromptError("random_point: the mask is empty")
    j = int(rng.integers(len(xs)))
    return np.array([xs[j], ys[j]], np.float64)


def jittered_box(mask: np.ndarray, rng: np.random.Generator, *, noise: float = 0.1) -> np.ndarray:
    """The tight box with SAM-style noise: each side moved by N(0, noise * side), at most 20 px per 1024 of image
    side, clipped to the image. float[4] XYXY."""
    h, w = mask.shape
    x0, y0, x1, y1 = tight_box(mask)
    bw, bh = x1 - x0 + 1, y1 - y0 + 1
    cap = 20 * max(h, w) / 1024 * 4
    d = np.clip(rng.normal(0, noise, 4) * np.array([bw, bh, bw, bh]), -cap, cap)
    box = np.array([x0, y0, x1, y1]) + d
    box = np.clip(box, 0, [w - 1, h - 1, w - 1, h - 1])
    return np.array([min(box[0], box[2]), min(box[1], box[3]), max(box[0], box[2]), max(box[1], box[3])])


def eval_prompts(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic evaluation prompts of a non-empty bool[H, W] mask: (point float[2] (x, y) farthest from the
    boundary by distance transform, tight box float[4] XYXY)."""
    if not np.any(mask):
        raise PromptError("eval_prompts: the mask is empty")
    return farthest_interior_point(mask), tight_box(mask)


def sample_prompts(instances: np.ndarray, ids: np.ndarray, n: int, rng: np.random.Generator, *,
                   box_fraction: float = 0.5, box_noise: float = 0.1) -> dict[str, torch.Tensor]:
    """`n` training prompts of one image: the first n - round(n * box_fraction) are one random positive point,
    the rest jittered boxes. Targets are drawn from `ids` (with replacement when fewer than n).

    Args:
        instances: int32[S, S] instance map in the model-input frame (0 = background / padding).
        ids: candidate instance ids (e.g. those large enough to train on); empty -> every prompt invalid.
        n: prompts per image.
        rng: random generator (the prompts are a pure function of its state).

    Returns:
        masks bool[n, S, S], points float32[n, 2] (x, y), boxes float32[n, 4] XYXY, valid bool[n].
    """
    S0, S1 = instances.shape
    masks = np.zeros((n, S0, S1), bool)
    points = np.zeros((n, 2), np.float32)
    boxes = np.zeros((n, 4), np.float32)
    valid = np.zeros(n, bool)
    n_box = int(round(n * box_fraction))
    if len(ids):
        chosen = rng.choice(ids, size=n, replace=len(ids) < n)
        for p, k in enumerate(chosen):
            m = instances == k
            masks[p], valid[p] = m, True
            points[p] = random_point(m, rng)
            if p >= n - n_box:
                boxes[p] = jittered_box(m, rng, noise=box_noise)
    return {"masks": torch.from_numpy(masks), "points": torch.from_numpy(points), "boxes": torch.from_numpy(boxes),
            "valid": torch.from_numpy(valid)}


def corrective_points(logits: torch.Tensor, target: torch.Tensor, rng: np.random.Generator
                      ) -> tuple[torch.Tensor, torch.Tensor]:
    """One corrective click per mask, well inside its larger error region (positive in a miss, negative in a
    false alarm; the object itself when there is no error). logits float[N, S, S], target bool[N, S, S] -> points
    float32[N, 2] (x, y), labels int64[N] (1 positive, 0 negative)."""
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

"""Pretraining data: natural-domain images rendered on the fly, each with its target masks and their point and box
prompts in the model-input frame, streamed in batches by a DataLoader worker."""

from __future__ import annotations

from collections.abc import Iterator

import cv2
import numpy as np
import torch

from backend.data.synthetic.natural import NaturalConfig, render_natural
from backend.models.preprocess import prepare_image
from backend.models.prompt import farthest_interior_point
from backend.training.pretrain.config import PretrainConfig

__all__ = ["input_masks", "make_sample", "NaturalStream"]


def _sizes(side: int, rng: np.random.Generator) -> tuple[int, int]:
    """A random (width, height) with the longest side = `side` (square, 4:3, 3:4, 16:9)."""
    r = rng.choice([1.0, 0.75, 0.75, 0.5625])
    short = int(round(side * r))
    return (side, short) if rng.random() < 0.7 else (short, side)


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
        self.image_size = cfg.input_size

    def __iter__(self) -> Iterator[tuple[int, dict[str, torch.Tensor]]]:
        step = self.start_step
        while True:
            rng = np.random.default_rng([self.cfg.seed, step])
            c = min(1.0, (step - self.stage_from) / max(self.cfg.curriculum_steps, 1))
            samples = [make_sample(rng, self.image_size, self.cfg.prompts_per_image, c,
                                   render_sides=self.cfg.render_sides) for _ in range(self.cfg.batch_images)]
            yield step, {k: torch.stack([s[k] for s in samples]) for k in samples[0]}
            step += 1

"""Frames -> training tensors: load a dataset (or the built-in "toy" domain), move each frame into the padded
model-input frame once, and draw seeded batches of images with their prompts.

Everything a training step reads is a pure function of (seed, step, micro-batch), which makes resumed runs
identical to uninterrupted ones.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from backend.data import open_dataset
from backend.data.frame import CameraIntrinsics, RGBDFrame
from backend.data.synthetic.natural import NaturalConfig, render_natural
from backend.errors import DatasetError
from backend.models.depth_fusion import depth_input
from backend.models.preprocess import prepare_image
from backend.training.config import PromptConfig
from backend.training.prompts import sample_prompts

__all__ = ["PreparedFrame", "prepare_frame", "toy_frame", "toy_frames", "load_frames", "batch_indices",
           "make_batch", "TOY_SPLITS"]

TOY_SPLITS = {"train": (1000, 16), "val": (2000, 8), "test": (3000, 8)}  # split -> (seed base, frames)


@dataclass(frozen=True)
class PreparedFrame:
    """One frame in the model-input frame (side S).

    Args:
        image: float32[3, S, S] SAM-normalised, zero-padded.
        depth: float32[1, S, S] metres, 0 = missing/padding (`depth_input`).
        instances: int32[S, S] instance map resized (nearest) and padded with 0.
        ids: int[K] instance ids with at least `min_area_px` pixels at input resolution.
    """

    image: torch.Tensor
    depth: torch.Tensor
    instances: np.ndarray
    ids: np.ndarray


def prepare_frame(frame: RGBDFrame, image_size: int, *, min_area_px: int = 4, square: bool = False) -> PreparedFrame:
    """Resize/normalise/pad one RGBDFrame for training at `image_size` (pixels); `square`: SAM 2's square resize."""
    image, geo = prepare_image(frame.rgb, image_size, square=square)
    inst = frame.instances
    if geo.resized_hw != geo.orig_hw:
        inst = cv2.resize(inst, (geo.resized_hw[1], geo.resized_hw[0]), interpolation=cv2.INTER_NEAREST)
    padded = np.zeros((image_size, image_size), np.int32)
    padded[: inst.shape[0], : inst.shape[1]] = inst
    ids, counts = np.unique(padded, return_counts=True)
    keep = ids[(ids > 0) & (counts >= min_area_px)]
    return PreparedFrame(image, depth_input(frame.depth, image_size), padded, keep)


def toy_frame(seed: int, *, width: int = 96, height: int = 72) -> RGBDFrame:
    """A tiny procedural RGB-D frame: natural-domain shapes (backend.data.synthetic.natural) standing in front
    of a tilted plane at ~1 m, nearer the later (front) they are drawn, with 2 % of depth missing."""
    rng = np.random.default_rng(seed)
    f = render_natural(rng, width=width, height=height, complexity=0.3,
                       config=NaturalConfig(min_objects=2, max_objects=4, supersample=1))
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    depth = 1.0 + 0.002 * v + 0.001 * u
    for k in f.instance_ids:
        depth[f.instances == k] = 0.9 - 0.05 * float(k) + 0.0005 * v[f.instances == k]
    depth[rng.random(depth.shape) < 0.02] = 0.0
    K = CameraIntrinsics(0.9 * width, 0.9 * width, width / 2, height / 2, width, height)
    return RGBDFrame(f.rgb, depth, K, f.instances, f.semantic, {"dataset": "toy", "frame_id": str(seed)})


def toy_frames(split: str | None, n: int | None = None) -> list[RGBDFrame]:
    """The toy domain's frames of `split` (train 16, val 8, test 8 by default; None = train)."""
    split = split or "train"
    if split not in TOY_SPLITS:
        raise DatasetError(f"the toy dataset has splits {list(TOY_SPLITS)}, not {split!r}")
    base, default_n = TOY_SPLITS[split]
    return [toy_frame(base + i) for i in range(n or default_n)]


def load_frames(dataset: str, *, split: str | None, fmt: str | None = None,
                max_frames: int | None = None) -> Sequence[RGBDFrame]:
    """Frames of a dataset root (any registered layout) or of "toy" / "toy:N" (N frames), in a stable order.

    Several roots joined by ";" are read one after the other (`max_frames` applies to each), so one run can
    train on a mix of domains.
    """
    if ";" in dataset:
        parts = [p for p in dataset.split(";") if p]
        return [f for p in parts for f in load_frames(p, split=split, fmt=fmt, max_frames=max_frames)]
    if dataset == "toy" or dataset.startswith("toy:"):
        n = int(dataset.split(":", 1)[1]) if ":" in dataset else None
        if max_frames:
            n = min(n or TOY_SPLITS.get(split or "train", (0, max_frames))[1], max_frames)
        return toy_frames(split, n)
    ds = open_dataset(dataset, fmt, split=split)
    n = len(ds) if max_frames is None else min(len(ds), max_frames)
    frames = list(ds.iter_frames(range(n)))
    if not frames:
        raise DatasetError(f"{dataset} (split {split!r}) has no readable frames to train or evaluate on")
    return frames


def batch_indices(step: int, micro: int, *, n_frames: int, batch_images: int, grad_accum: int, seed: int) -> list[int]:
    """Frame indices of micro-batch `micro` of optimisation step `step`: consecutive slices of one seeded
    permutation per epoch (every frame is seen once per epoch)."""
    k = (step * grad_accum + micro) * batch_images
    out = []
    for j in range(k, k + batch_images):
        epoch, pos = divmod(j, n_frames)
        out.append(int(np.random.default_rng([seed, 17, epoch]).permutation(n_frames)[pos]))
    return out


def steps_for_epochs(epochs: int, *, n_frames: int, batch_images: int, grad_accum: int) -> int:
    """Optimisation steps covering `epochs` passes over `n_frames`."""
    return max(1, math.ceil(epochs * n_frames / (batch_images * grad_accum)))


def make_batch(frames: Sequence[PreparedFrame], cfg: PromptConfig, rng: np.random.Generator) -> dict[str, torch.Tensor]:
    """Stack prepared frames with `cfg.prompts_per_image` sampled prompts each.

    Returns: image float32[B, 3, S, S], depth float32[B, 1, S, S], masks bool[B, P, S, S],
    points float32[B, P, 2], boxes float32[B, P, 4], valid bool[B, P] (the first P - round(P*box_fraction)
    prompts of every image are points, the rest boxes).
    """
    per = [sample_prompts(f.instances, f.ids, cfg.prompts_per_image, rng, box_fraction=cfg.box_fraction,
                          box_noise=cfg.box_noise) for f in frames]
    out = {k: torch.stack([p[k] for p in per]) for k in per[0]}
    out["image"] = torch.stack([f.image for f in frames])
    out["depth"] = torch.stack([f.depth for f in frames])
    return out

"""Simulated annotation of a sequence against ground truth: one click + propagation vs a click on every frame.

Protocols (the click is the project's deterministic point prompt: the object's farthest interior point, the
best of SAM's three candidates):
- `every-frame`: the click on every frame (clicks = frames per object);
- `propagate`: the click on the first frame, propagation with the stop rule; at each flagged frame the user's
  correction is the click there (on that frame's ground truth), accepted, and propagation resumes; corrections
  = the flagged frames (clicks = 1 + corrections);
- `propagate-no-stop`: the click on the first frame, propagation with the stop rule switched off (only an
  object that is lost stops), no corrections.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING, Mapping, Sequence

import numpy as np

from backend.data.frame import RGBDFrame
from backend.errors import ConfigError
from backend.models.predictor import SamPredictor
from backend.models.prompt import Prompt, farthest_interior_point
from backend.sequences.jf import jf_sequence
from backend.sequences.propagate import PropagationConfig, Track, propagate

if TYPE_CHECKING:
    from backend.sequences.memory import Sam2MemoryPropagator

__all__ = ["PROTOCOLS", "click_mask", "ground_truth", "run_protocol"]

PROTOCOLS = ("every-frame", "propagate", "propagate-no-stop")


def click_mask(predictor: SamPredictor, frame: RGBDFrame, gt: np.ndarray) -> np.ndarray:
    """bool[H, W]: the model's best mask for one click at `gt`'s farthest interior point (empty gt -> empty)."""
    if not gt.any():
        return np.zeros_like(gt)
    x, y = farthest_interior_point(gt)
    predictor.set_image(frame)
    p = predictor.predict(Prompt.point(x, y), multimask=True)
    return np.asarray(p.best_mask, bool)


def ground_truth(frames: Sequence[RGBDFrame], *, min_area_px: int = 64) -> dict[int, list[np.ndarray]]:
    """Object id -> per-frame bool masks, for the objects covering >= `min_area_px` on the first frame."""
    first = frames[0].instances
    ids = [int(k) for k in np.unique(first) if k > 0 and int((first == k).sum()) >= min_area_px]
    return {k: [f.instances == k for f in frames] for k in ids}


def run_protocol(predictor: SamPredictor, frames: Sequence[RGBDFrame], gt: Mapping[int, list[np.ndarray]],
                 protocol: str, *, config: PropagationConfig = PropagationConfig(),
                 memory: Sam2MemoryPropagator | None = None) -> dict:
    """Annotate `frames` by `protocol` and score it. The clicks are `predictor`'s; propagation is `memory`'s
    (SAM 2's own memory, `backend.sequences.memory`) when given, else the model-agnostic `propagate` with `predictor`.

    Returns {"protocol", "frames", "objects", "clicks", "corrections", "j", "f", "jf", "per_object"}: clicks and
    corrections summed over objects; J, F, J&F as `jf_sequence`.
    """
    if protocol not in PROTOCOLS:
        raise ConfigError(f"unknown protocol {protocol!r}: choose one of {PROTOCOLS}")
    n = len(frames)
    shape = frames[0].instances.shape
    pred: dict[int, list[np.ndarray]] = {}
    clicks = corrections = 0
    if protocol == "every-frame":
        for i, f in enumerate(frames):
            for k, g in gt.items():
                pred.setdefault(k, []).append(click_mask(predictor, f, g[i]))
                clicks += int(g[i].any())
    else:
        cfg = replace(config, direction="forward")
        if protocol == "propagate-no-stop":
            cfg = replace(cfg, min_score=0.0, max_score_drop=1.0, max_area_ratio=1e9, max_centroid_shift=1.0)
        track = Track(n)
        for k, g in gt.items():
            first = click_mask(predictor, frames[0], g[0])
            if not first.any():  # the model gave nothing for the click: nothing to carry
                continue
            track.accept(k, 0, first)
            clicks += 1
        objs = track.objects()
        start = {k: 0 for k in objs}
        while objs:
            for s in sorted({start[k] for k in objs}):
                todo = [k for k in objs if start[k] == s]
                if memory is not None:
                    memory.propagate(frames, track, start=s, objects=todo, config=cfg)
                else:
                    propagate(predictor, frames, track, start=s, objects=todo, config=cfg)
            nxt = []
            for k in objs:
                flags = [f for f in track.flagged(k) if f > start[k]]
                if protocol == "propagate" and flags:
                    f = flags[0]
                    m = click_mask(predictor, frames[f], gt[k][f])
                    if m.any():
                        track.accept(k, f, m)
                        clicks += 1
                        corrections += 1
                        start[k] = f
                        nxt.append(k)
                        continue
            objs = nxt
        pred = {k: track.mask_stack(k, shape) for k in gt}
    score = jf_sequence(pred, gt)
    return {"protocol": protocol, "frames": n, "objects": len(gt), "clicks": clicks, "corrections": corrections,
            "j": score.j, "f": score.f, "jf": score.jf, "per_object": score.to_dict()["objects"]}

"""J&F (DAVIS, Perazzi et al. 2016; Pont-Tuset et al. 2017) of masks propagated through a sequence (pure numpy).

J is the region similarity (IoU) and F the boundary F-measure, here the project's boundary F1 with its 2 px
tolerance (`backend.training.metrics.boundary_f1`). Each is averaged per object over the frames of a sequence,
then over objects; J&F = (J + F) / 2. A frame where an object is absent from both the ground truth and the
prediction scores 1 on both; absent from one only, 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from backend.training.metrics import boundary_f1, iou

__all__ = ["ObjectScore", "SequenceScore", "jf_object", "jf_sequence"]

BOUNDARY_TOL_PX = 2.0  # the project's boundary-F1 tolerance (DESIGN: prompts and metrics)


@dataclass(frozen=True)
class ObjectScore:
    """J, F and J&F of one object over the frames of one sequence (means over frames), with the per-frame values."""

    obj: int
    j: float
    f: float
    j_frames: tuple[float, ...]
    f_frames: tuple[float, ...]

    @property
    def jf(self) -> float:
        return (self.j + self.f) / 2.0


@dataclass(frozen=True)
class SequenceScore:
    """J, F and J&F of a sequence: the means over its objects of each object's frame means."""

    objects: tuple[ObjectScore, ...]

    @property
    def j(self) -> float:
        return float(np.mean([o.j for o in self.objects])) if self.objects else float("nan")

    @property
    def f(self) -> float:
        return float(np.mean([o.f for o in self.objects])) if self.objects else float("nan")

    @property
    def jf(self) -> float:
        return (self.j + self.f) / 2.0

    def to_dict(self) -> dict:
        return {"j": self.j, "f": self.f, "jf": self.jf, "n_objects": len(self.objects),
                "objects": {str(o.obj): {"j": o.j, "f": o.f, "jf": o.jf} for o in self.objects}}


def jf_object(pred: Sequence[np.ndarray], gt: Sequence[np.ndarray], *, obj: int = 0,
              tol_px: float = BOUNDARY_TOL_PX) -> ObjectScore:
    """J and F of one object.

    Args:
        pred, gt: per frame, bool[H, W] masks of the object (the same number of frames, same sizes).
        obj: the object's id, carried into the result.
        tol_px: boundary matching tolerance in pixels.
    """
    if len(pred) != len(gt) or not gt:
        raise ValueError(f"jf_object: {len(pred)} predicted vs {len(gt)} ground-truth frames (need the same, > 0)")
    js = tuple(iou(p, g) for p, g in zip(pred, gt))
    fs = tuple(boundary_f1(p, g, tol_px=tol_px)[0] for p, g in zip(pred, gt))
    return ObjectScore(int(obj), float(np.mean(js)), float(np.mean(fs)), js, fs)


def jf_sequence(pred: Mapping[int, Sequence[np.ndarray]], gt: Mapping[int, Sequence[np.ndarray]], *,
                tol_px: float = BOUNDARY_TOL_PX) -> SequenceScore:
    """J&F of a sequence: per object over its frames, then over objects (the objects of `gt`).

    Args:
        pred: object id -> per-frame bool[H, W] masks; an object missing here counts as empty in every frame.
        gt: object id -> per-frame bool[H, W] ground-truth masks.
    """
    out = []
    for k in sorted(gt):
        g = gt[k]
        p = pred.get(k) or [np.zeros_like(np.asarray(m, bool)) for m in g]
        out.append(jf_object(p, g, obj=k, tol_px=tol_px))
    return SequenceScore(tuple(out))

"""Evaluation with deterministic prompts: per object instance, the interior point farthest from the boundary
(SAM's 3 masks, the one its IoU head ranks first) and the tight box; IoU and boundary F1 at the frame's
original resolution; latency per frame. mIoU = mean over the instances of a dataset (background excluded);
the overall figure is the mean over datasets.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from backend.data.frame import RGBDFrame
from backend.models.depth_fusion import depth_input
from backend.models.preprocess import prepare_image, to_input_boxes, to_input_coords
from backend.models.refine import GuidedRefineConfig, frame_masks, guide_stats
from backend.training.metrics import boundary_f1, diagonal_tolerance, iou
from backend.training.prompts import eval_prompts

__all__ = ["EvalResult", "evaluate", "evaluate_frames", "PROMPTS", "METRICS"]

PROMPTS = ("point", "box")
METRICS = ("miou", "bf1_2px", "bf1_diag")


@dataclass
class EvalResult:
    """Scores per dataset and overall (mean over datasets).

    datasets[name] = {"n_frames", "n_instances", "point": {miou, bf1_2px, bf1_diag}, "box": {...},
    "latency_ms": {"frame", "embed"}, "per_instance": {"point_iou": [...], "box_iou": [...], "frame": [...]}}
    ("frame": the position, among the evaluated frames, of the frame each instance belongs to; a frame bootstrap
    resamples by it).
    overall = {"point": {...}, "box": {...}, "latency_ms": {...}}.
    """

    datasets: dict[str, dict[str, Any]] = field(default_factory=dict)
    overall: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"datasets": self.datasets, "overall": self.overall}

    def score(self, prompt: str = "point", metric: str = "miou") -> float:
        """The overall value of one metric, e.g. score("box", "bf1_2px")."""
        return float(self.overall[prompt][metric])


MODEL_DEFAULT = "model"  # evaluate(..., refine=MODEL_DEFAULT): the model's own mask upscale (AdaptedSAM.mask_refine)


def _refine_config(model, refine: GuidedRefineConfig | None | str) -> GuidedRefineConfig | None:
    if refine == MODEL_DEFAULT:
        return getattr(model, "mask_refine", None)
    if refine is not None and not isinstance(refine, GuidedRefineConfig):
        raise ValueError(f"evaluate(refine=...) takes {MODEL_DEFAULT!r}, a GuidedRefineConfig or None, got {refine!r}")
    return refine


@torch.no_grad()
def evaluate_frames(model, frames: Sequence[RGBDFrame], *, device: str | torch.device = "cpu",
                    refine: GuidedRefineConfig | None | str = MODEL_DEFAULT) -> dict[str, Any]:
    """Scores of `model` (an AdaptedSAM) on frames of one dataset (see EvalResult.datasets).

    `refine`: how masks are upscaled to the frame, as the predictor does it: the model's default (the guided
    filter for sam-tiny), a `GuidedRefineConfig`, or None for SAM's bilinear upscale."""
    model.eval()
    S = model.image_size
    rcfg = _refine_config(model, refine)
    per = {f"{p}_{m}": [] for p in PROMPTS for m in ("iou", "bf1_2px", "bf1_diag")}
    lat, lat_emb, n_frames, frame_of = [], [], 0, []
    for frame in frames:
        ids = frame.instance_ids
        if not len(ids):
            continue
        n_frames += 1
        image, geo = prepare_image(frame.rgb, S, square=model.square_input)
        d_in = depth_input(frame.depth, S)[None].to(device) if model.uses_depth else None
        gts = [frame.instances == k for k in ids]
        prompts = [eval_prompts(m) for m in gts]
        pts = torch.tensor(to_input_coords(np.stack([p for p, _ in prompts]), geo), dtype=torch.float32)
        bxs = torch.tensor(to_input_boxes(np.stack([b for _, b in prompts]), geo), dtype=torch.float32)
        K = len(ids)
        t0 = time.perf_counter()
        emb = model.embed(image[None].to(device), d_in)
        t1 = time.perf_counter()
        lm, sc = model.decode(emb, points=pts[None, :, None].to(device), multimask=True,
                              labels=torch.ones(1, K, 1, dtype=torch.long, device=device))
        pick = sc[0].argmax(-1)
        point_low = lm[0, torch.arange(K), pick]
        lb, _ = model.decode(emb, boxes=bxs[None].to(device), multimask=False)
        stats = guide_stats(frame.rgb, rcfg) if rcfg is not None else None
        point_masks = frame_masks(point_low, geo, stats)
        box_masks = frame_masks(lb[0, :, 0], geo, stats)
        lat.append((time.perf_counter() - t0) * 1000)
        lat_emb.append((t1 - t0) * 1000)
        tol_diag = diagonal_tolerance(frame.height, frame.width)
        frame_of += [n_frames - 1] * K
        for gt, pm, bm in zip(gts, point_masks, box_masks):
            for name, pred in (("point", pm), ("box", bm)):
                per[f"{name}_iou"].append(iou(pred, gt))
                per[f"{name}_bf1_2px"].append(boundary_f1(pred, gt, tol_px=2.0)[0])
                per[f"{name}_bf1_diag"].append(boundary_f1(pred, gt, tol_px=tol_diag)[0])
    mean = lambda v: float(np.mean(v)) if v else float("nan")  # noqa: E731
    out: dict[str, Any] = {"n_frames": n_frames, "n_instances": len(per["point_iou"]),
                           "mask_refine": rcfg.to_dict() if rcfg is not None else None}
    for p in PROMPTS:
        out[p] = {"miou": mean(per[f"{p}_iou"]), "bf1_2px": mean(per[f"{p}_bf1_2px"]),
                  "bf1_diag": mean(per[f"{p}_bf1_diag"])}
    out["latency_ms"] = {"frame": mean(lat), "embed": mean(lat_emb)}
    out["per_instance"] = {f"{p}_iou": [round(v, 5) for v in per[f"{p}_iou"]] for p in PROMPTS}
    out["per_instance"]["frame"] = frame_of
    return out


def evaluate(model, dataset: str | Sequence[RGBDFrame] | Mapping[str, str | Sequence[RGBDFrame]], *,
             split: str | None = "test", name: str | None = None, fmt: str | None = None,
             max_frames: int | None = None, device: str | torch.device | None = None,
             refine: GuidedRefineConfig | None | str = MODEL_DEFAULT) -> EvalResult:
    """Evaluate an AdaptedSAM (e.g. from `load_run`) with deterministic point and box prompts.

    Args:
        model: AdaptedSAM.
        dataset: a dataset root or "toy" (read with `split`), a sequence of frames, or {name: either} for
            several datasets (overall = mean over datasets).
        split: split read when `dataset` names a root.
        name: dataset name for a single dataset (default: its folder name, or "frames").
        max_frames: evaluate at most this many frames per dataset.
        device: where the model runs (default: the model's device).
        refine: mask upscale (see `evaluate_frames`); the default is the model's own, as the studio shows it.
    """
    from backend.training.data import load_frames

    dev = device or next(model.parameters()).device
    items = dict(dataset) if isinstance(dataset, Mapping) else {
        name or (str(dataset).rstrip("/").split("/")[-1] if isinstance(dataset, str) else "frames"): dataset}
    res = EvalResult()
    for nm, ds in items.items():
        frames = load_frames(ds, split=split, fmt=fmt, max_frames=max_frames) if isinstance(ds, str) else \
            list(ds)[: max_frames or None]
        res.datasets[nm] = evaluate_frames(model, frames, device=dev, refine=refine)
    for p in PROMPTS:
        res.overall[p] = {m: float(np.nanmean([d[p][m] for d in res.datasets.values()])) for m in METRICS}
    res.overall["latency_ms"] = {k: float(np.nanmean([d["latency_ms"][k] for d in res.datasets.values()]))
                                 for k in ("frame", "embed")}
    return res

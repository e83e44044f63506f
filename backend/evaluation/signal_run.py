"""Label-free signals of real predictions: a `SamPredictor`'s masks scored by `backend.evaluation.signals`.

`prediction_signals` scores one decoded prompt (SAM's predicted IoU, the stability score of its upscaled logits,
agreement under prompt jitter re-decoded through the same predictor, and the two depth signals);
`labelled_signals` does it for every labelled instance of a frame, prompted at its farthest interior point (the
click protocol's first click), for several models at once, with each model's disagreement with the others and
the true IoU beside the signals (the rows the validation bench fits and scores); `everything_signals` scores the
masks of "segment everything" on an unlabelled frame.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from backend.data.frame import RGBDFrame
from backend.evaluation.signals import (depth_boundary_agreement, depth_spread, disagreement, jitter_agreement,
                                        mask_iou, stability)
from backend.models.prediction import MaskPrediction
from backend.models.preprocess import upscale_logits
from backend.models.prompt import Prompt
from backend.training.prompts import eval_prompts

__all__ = ["prediction_signals", "labelled_signals", "everything_signals", "JITTER_K"]

JITTER_K = 4  # re-prompts per mask: 4 decoder runs (the embedding is cached)


def _jitter_segment(predictor: Any, prompt: Prompt, refine: bool = True):
    """A point -> mask function that replaces the prompt's first positive point (the rest kept as they are)."""
    pos = int(np.flatnonzero(prompt.labels == 1)[0])
    single = prompt.n_points == 1 and prompt.box is None

    def segment(point: np.ndarray) -> np.ndarray:
        pts = np.array(prompt.points, np.float64)
        pts[pos] = point
        p = predictor.predict(Prompt(points=pts, labels=prompt.labels, box=prompt.box), multimask=single,
                              refine=refine)
        return p.best_mask

    return segment


def prediction_signals(predictor: Any, frame: RGBDFrame, prompt: Prompt, pred: MaskPrediction, index: int, *,
                       k: int = JITTER_K, seed: int = 0, refine: bool = True) -> dict[str, float]:
    """The single-model signals of candidate `index` of `pred`, which `predictor` decoded from `prompt` on `frame`.

    Args:
        predictor: a `SamPredictor` with `frame` set. prompt: points (x, y) / box in frame pixels.
        k, seed: jitter re-prompts and their seed (a prompt without a positive point gets jitter NaN).
        refine: decode the jitter prompts with the predictor's mask refinement (as `pred` was decoded).
    Returns:
        {"predicted_iou", "stability", "jitter", "depth_boundary", "depth_spread" (metres)}; NaN = not available.
    """
    mask = pred.masks[index]
    logits = upscale_logits(torch.from_numpy(np.asarray(pred.low_res_logits[index], np.float32)),
                            predictor.geometry).numpy()
    has_point = prompt.n_points > 0 and bool((prompt.labels == 1).any())
    jit = float("nan")
    if has_point:
        first = prompt.points[int(np.flatnonzero(prompt.labels == 1)[0])]
        jit = jitter_agreement(_jitter_segment(predictor, prompt, refine), mask, first, k=k, seed=seed)
    return {"predicted_iou": float(pred.scores[index]), "stability": stability(logits),
            "jitter": jit, "depth_boundary": depth_boundary_agreement(mask, frame.depth),
            "depth_spread": depth_spread(mask, frame.depth)}


def labelled_signals(predictors: Mapping[str, Any], frame: RGBDFrame, *, frame_id: str = "", min_area_px: int = 64,
                     max_instances: int | None = None, k: int = JITTER_K, seed: int = 0, refine: bool = True
                     ) -> list[dict[str, Any]]:
    """One row per (model, labelled instance) of `frame`: the signals of its first-click mask and its true IoU.

    Each instance of at least `min_area_px` pixels is prompted at its farthest interior point (SAM's best of three
    masks kept, as the click protocol's click 1); "disagreement" is the mean of 1 - IoU with every other model's
    mask for the same prompt (NaN with one model). refine: the predictors' mask refinement on every decode (False:
    SAM's bilinear upscale, several times cheaper on a CPU).

    Returns:
        rows {"frame_id", "instance_id", "model", "iou", "area_px", <signals>}.
    """
    ids = [int(i) for i in frame.instance_ids if int((frame.instances == i).sum()) >= min_area_px]
    if max_instances is not None:
        ids = ids[:max_instances]
    masks: dict[tuple[str, int], np.ndarray] = {}
    rows: list[dict[str, Any]] = []
    for name, predictor in predictors.items():
        predictor.set_image(frame)
        for i in ids:
            gt = frame.instances == i
            point, _ = eval_prompts(gt)
            prompt = Prompt(points=point[None], labels=np.ones(1, np.int64))
            pred = predictor.predict(prompt, multimask=True, refine=refine)
            best = pred.best
            masks[name, i] = pred.masks[best]
            rows.append({"frame_id": frame_id or str(frame.meta.get("index", "")), "instance_id": i,
                         "model": name, "iou": round(mask_iou(pred.masks[best], gt), 6), "area_px": int(gt.sum()),
                         **{s: round(v, 6) if np.isfinite(v) else None for s, v in
                            prediction_signals(predictor, frame, prompt, pred, best, k=k, seed=seed + i,
                                                               refine=refine).items()}})
    for r in rows:
        others = [disagreement(masks[r["model"], r["instance_id"]], masks[o, r["instance_id"]])
                  for o in predictors if o != r["model"]]
        r["disagreement"] = round(float(np.mean(others)), 6) if others else None
    return rows


def everything_signals(predictor: Any, frame: RGBDFrame, masks: list[dict[str, Any]], *, k: int = JITTER_K,
                       seed: int = 0) -> list[dict[str, float]]:
    """The single-model signals of each "segment everything" mask of `frame` (`backend.models.everything` records;
    the predictor has `frame` set). Predicted IoU and stability come from the generator itself (the same
    definitions); jitter re-prompts near each mask's grid point; the depth signals read `frame.depth`."""
    out = []
    for j, m in enumerate(masks):
        seg = np.asarray(m["segmentation"], bool)
        point = np.asarray(m["point_coords"][0], np.float64)
        prompt = Prompt(points=point[None], labels=np.ones(1, np.int64))
        # the generator's masks are SAM's bilinear upscale: the jitter masks are decoded the same way
        jit = jitter_agreement(_jitter_segment(predictor, prompt, False), seg, point, k=k, seed=seed + j)
        out.append({"predicted_iou": float(m["predicted_iou"]), "stability": float(m["stability_score"]),
                    "jitter": jit, "depth_boundary": depth_boundary_agreement(seg, frame.depth),
                    "depth_spread": depth_spread(seg, frame.depth)})
    return out

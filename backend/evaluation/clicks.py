"""Annotation effort: the RITM click protocol (Sofiiuk et al. 2021) and the clicks it takes to reach an IoU.

The simulated annotator (`next_click`, pure numpy) clicks where RITM's `Clicker` does: on the error region whose
deepest pixel lies farthest from that region's boundary (false negatives -> a positive click, false positives -> a
negative one; a tie goes to the negative click, as in RITM), at that deepest pixel (distance transform with the
image border counting as boundary; ties: the first pixel in row-major order), never on a pixel clicked before.
With nothing predicted yet the only error is the whole object, so click 1 is the object's farthest interior point.

`click_sequence` runs the protocol through a `SamPredictor`: click 1 keeps SAM's best-scored of its three masks,
every later click decodes all clicks so far with the previous low-res logits as `mask_input` (SAM's own
interactive protocol), up to `max_clicks`; the IoU after every click is recorded. `noc` and `effort_stats`
turn those IoU curves into NoC@85 / NoC@90 (an object that never reaches the IoU counts `max_clicks` and is a
failure) and mIoU after k clicks.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import ndimage

from backend.errors import PromptError

__all__ = ["Click", "next_click", "click_sequence", "noc", "effort_stats", "THRESHOLDS"]

THRESHOLDS = (0.85, 0.90)


@dataclass(frozen=True)
class Click:
    """One simulated click: pixel (x, y) of the frame, positive (on the object) or negative (not the object)."""

    x: int
    y: int
    positive: bool

    def to_list(self) -> list[int]:
        """[x, y, label] with label 1 = positive, 0 = negative (the records' JSON form)."""
        return [self.x, self.y, int(self.positive)]


def _depth(region: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    """Distance of every pixel of `region` to its boundary (the image border counts), 0 where not `allowed`.

    The transform runs on the region's bounding box padded by one False pixel (as `farthest_interior_point`):
    for a pixel inside, the padding straight across is at least as near as anything beyond it, so the distances
    are those of the full frame, at the cost of the box only."""
    out = np.zeros(region.shape, np.float64)
    rows = np.flatnonzero(region.any(axis=1))
    if rows.size:
        cols = np.flatnonzero(region.any(axis=0))
        r0, r1, c0, c1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
        out[r0:r1, c0:c1] = ndimage.distance_transform_edt(np.pad(region[r0:r1, c0:c1], 1))[1:-1, 1:-1]
    return out * allowed


def next_click(pred: np.ndarray, gt: np.ndarray, *, clicked: np.ndarray | None = None) -> Click | None:
    """Where the RITM annotator clicks next, or None when the prediction has no error left to click on.

    Args:
        pred: bool[H, W], the current predicted mask (all False before the first click).
        gt: bool[H, W], the object's ground-truth mask (non-empty).
        clicked: bool[H, W], pixels already clicked (they are never clicked again); None = none.

    Returns:
        The click at the deepest pixel of the error region that is deepest: false negatives -> positive,
        false positives -> negative (a tie of depths -> negative, as RITM).
    """
    pred, gt = np.asarray(pred, bool), np.asarray(gt, bool)
    if pred.shape != gt.shape:
        raise PromptError(f"next_click: prediction {pred.shape} and ground truth {gt.shape} differ in shape")
    if not gt.any():
        raise PromptError("next_click: the ground-truth mask is empty; there is no object to click on")
    allowed = np.ones(gt.shape, bool) if clicked is None else ~np.asarray(clicked, bool)
    fn = _depth(gt & ~pred, allowed)
    fp = _depth(pred & ~gt, allowed)
    fn_max, fp_max = float(fn.max()), float(fp.max())
    if fn_max == 0.0 and fp_max == 0.0:
        return None
    positive = fn_max > fp_max
    dt = fn if positive else fp
    y, x = np.unravel_index(int(np.argmax(dt)), dt.shape)  # the first maximum in row-major order
    return Click(int(x), int(y), positive)


def click_sequence(predictor: Any, gt: np.ndarray, *, max_clicks: int = 20) -> dict[str, Any]:
    """Run the click protocol on one object of the predictor's current image.

    Args:
        predictor: a `SamPredictor` with the frame already set (`set_image`).
        gt: bool[H, W] ground truth of the object at the frame's resolution.
        max_clicks: clicks at most (20 in RITM, SimpleClick and SAM's figure).

    Returns:
        {"clicks": [[x, y, label], ...], "ious": [IoU after click 1, 2, ...] (always `max_clicks` long: once no
        error is left to click on, the last IoU carries forward), "scores": predicted IoU after each click,
        "mask": bool[H, W] the final mask}.
    """
    from backend.models.prompt import Prompt  # light; kept here so this module's maths imports without torch
    from backend.training.metrics import iou

    if max_clicks < 1:
        raise PromptError(f"click_sequence: max_clicks must be >= 1, got {max_clicks}")
    gt = np.asarray(gt, bool)
    clicked = np.zeros(gt.shape, bool)
    pred_mask = np.zeros(gt.shape, bool)
    clicks: list[Click] = []
    ious: list[float] = []
    scores: list[float] = []
    logits = None
    for k in range(max_clicks):
        c = next_click(pred_mask, gt, clicked=clicked)
        if c is None:  # a perfect mask: nothing left to correct
            ious.extend([ious[-1]] * (max_clicks - k))
            scores.extend([scores[-1]] * (max_clicks - k))
            break
        clicks.append(c)
        clicked[c.y, c.x] = True
        prompt = Prompt(points=np.array([[cl.x, cl.y] for cl in clicks], np.float64),
                        labels=np.array([int(cl.positive) for cl in clicks], np.int64), mask_input=logits)
        p = predictor.predict(prompt, multimask=k == 0)
        best = p.best
        pred_mask = p.masks[best]
        logits = p.low_res_logits[best]
        ious.append(round(iou(pred_mask, gt), 6))
        scores.append(round(float(p.scores[best]), 6))
    return {"clicks": [c.to_list() for c in clicks], "ious": ious, "scores": scores, "mask": pred_mask}


def noc(ious: Sequence[float], threshold: float, *, max_clicks: int | None = None) -> tuple[int, bool]:
    """Number of clicks to reach `threshold` IoU: (the first k whose IoU >= threshold, True), or
    (max_clicks, False) when it is never reached (max_clicks defaults to len(ious))."""
    n = len(ious) if max_clicks is None else int(max_clicks)
    for k, v in enumerate(ious[:n], start=1):
        if v >= threshold:
            return k, True
    return n, False


def effort_stats(curves: Sequence[Sequence[float]], *, max_clicks: int) -> dict[str, Any]:
    """NoC@85 / NoC@90, failures (never reaching 90 %) and mIoU after k clicks over objects.

    Args:
        curves: one IoU-after-each-click list per object (each `max_clicks` long).
        max_clicks: the protocol's click limit.

    Returns:
        {"n", "noc85", "noc90" (means over objects, a failure counting max_clicks), "fail85", "fail90" (objects
        never reaching the IoU), "miou_at": [mIoU after 1, ..., max_clicks clicks]}; means are None for n = 0.
    """
    out: dict[str, Any] = {"n": len(curves)}
    for t in THRESHOLDS:
        res = [noc(c, t, max_clicks=max_clicks) for c in curves]
        tag = f"{round(t * 100)}"
        out[f"noc{tag}"] = float(np.mean([k for k, _ in res])) if res else None
        out[f"fail{tag}"] = sum(not ok for _, ok in res)
    if curves:
        arr = np.array([list(c)[:max_clicks] for c in curves], np.float64)
        out["miou_at"] = [round(float(v), 6) for v in arr.mean(axis=0)]
    else:
        out["miou_at"] = []
    return out

"""Annotation effort over click records (pure): NoC@85/90, failures and mIoU after k clicks per model and per
attribute bin, the objects that cost most clicks, and paired tests of one model's clicks against another's.

A click record is what `backend.evaluation.runner` writes for `prompt == "clicks"`: the instance's keys and
attributes plus "ious" (IoU after each click) and "clicks" ([x, y, label] per click).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from backend.evaluation.breakdown import BINS, CATEGORICAL, _bin_order, bin_of
from backend.evaluation.clicks import effort_stats, noc

__all__ = ["effort_summary", "costliest", "paired_clicks", "instance_key"]


def instance_key(r: dict[str, Any]) -> tuple[str, int, int]:
    """(dataset, frame index, instance id): what pairs two models' records of one object."""
    return (str(r["dataset"]), int(r["frame_index"]), int(r["instance_id"]))


def _clicks(records: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in records if r.get("prompt") == "clicks" and r.get("ious")]


def effort_summary(records: Sequence[dict[str, Any]], *, max_clicks: int) -> dict[str, Any]:
    """Per model: `effort_stats` over its objects, and NoC / mIoU@1 per attribute bin.

    Returns:
        {"max_clicks", "models": [...], "overall": {model: {n, noc85, noc90, fail85, fail90, miou_at}},
         "by": {attribute: {model: {bin: {n, noc85, noc90, fail90, miou1}}}}, "bins": {attribute: [labels]}}
    """
    recs = _clicks(records)
    models = list(dict.fromkeys(r["model"] for r in recs))
    of = {m: [r for r in recs if r["model"] == m] for m in models}
    overall = {m: effort_stats([r["ious"] for r in of[m]], max_clicks=max_clicks) for m in models}
    by: dict[str, Any] = {}
    bins: dict[str, list[str]] = {}
    for attr in (*BINS, *CATEGORICAL):
        seen = {bin_of(attr, r.get(attr)) for r in recs} - {None}
        if not seen:
            continue
        order = [b for b in _bin_order(attr) if b in seen] if attr in BINS else sorted(seen)
        bins[attr] = order
        by[attr] = {}
        for m in models:
            cells = {}
            for b in order:
                st = effort_stats([r["ious"] for r in of[m] if bin_of(attr, r.get(attr)) == b], max_clicks=max_clicks)
                cells[b] = {"n": st["n"], "noc85": st["noc85"], "noc90": st["noc90"], "fail90": st["fail90"],
                            "miou1": st["miou_at"][0] if st["miou_at"] else None}
            by[attr][m] = cells
    return {"max_clicks": max_clicks, "models": models, "overall": overall, "by": by, "bins": bins}


def costliest(records: Sequence[dict[str, Any]], model: str, *, threshold: float = 0.90,
              limit: int | None = None) -> list[dict[str, Any]]:
    """`model`'s click records, most clicks to `threshold` first (ties: lower final IoU first)."""
    recs = [r for r in _clicks(records) if r["model"] == model]
    cost = lambda r: noc(r["ious"], threshold)[0]  # noqa: E731
    out = sorted(recs, key=lambda r: (-cost(r), r["ious"][-1]))
    return out if limit is None else out[:limit]


def paired_clicks(records: Sequence[dict[str, Any]], reference: str, other: str, *, threshold: float = 0.90,
                  max_clicks: int) -> dict[str, Any]:
    """NoC of `other` against `reference` on the objects both were run on: Wilcoxon signed-rank over objects.

    Returns:
        {"n", "threshold", "noc_ref", "noc_other" (means), "saved" (mean clicks saved by `other`, > 0 = fewer
         clicks), "p" (two-sided Wilcoxon, zero differences dropped; 1.0 when every difference is 0),
         "fewer", "more" (objects where `other` needs fewer / more clicks)}.
    """
    from scipy.stats import wilcoxon

    recs = _clicks(records)
    a = {instance_key(r): noc(r["ious"], threshold, max_clicks=max_clicks)[0] for r in recs if r["model"] == reference}
    b = {instance_key(r): noc(r["ious"], threshold, max_clicks=max_clicks)[0] for r in recs if r["model"] == other}
    keys = sorted(set(a) & set(b))
    x = np.array([a[k] for k in keys], np.float64)
    y = np.array([b[k] for k in keys], np.float64)
    d = x - y
    p = float(wilcoxon(d, zero_method="wilcox").pvalue) if np.any(d != 0) else 1.0
    return {"n": len(keys), "threshold": threshold, "noc_ref": float(x.mean()) if keys else None,
            "noc_other": float(y.mean()) if keys else None, "saved": float(d.mean()) if keys else None, "p": p,
            "fewer": int((d > 0).sum()), "more": int((d < 0).sum())}

"""Summaries of evaluation records (pure): per-model means, the same by attribute bin, and fixed / broken
between two models on the same instances.

A record is one (instance, model) dict as written to `instances.jsonl` by `backend.evaluation.runner`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["BINS", "CATEGORICAL", "bin_of", "summarize", "fixed_broken"]

# numeric attribute -> ascending bin edges (a value v falls in the first bin whose upper edge is > v)
BINS: dict[str, tuple[float, ...]] = {
    "area_px": (256.0, 1024.0, 4096.0, 16384.0),
    "depth_valid": (0.25, 0.5, 0.75, 0.95),
    "mean_depth_m": (0.6, 0.9, 1.2, 1.6),
    "occlusion": (0.1, 0.3, 0.5),
}
CATEGORICAL = ("material", "family", "touches_border")
METRICS = ("iou", "bf1")


def bin_of(attribute: str, value: Any) -> str | None:
    """The label of the bin `value` falls in ('< 256', '256-1024', ..., '>= 16384'); None for a missing value."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return None
    if attribute not in BINS:
        return str(value)
    edges = BINS[attribute]
    fmt = lambda x: f"{x:g}"  # noqa: E731
    for i, hi in enumerate(edges):
        if value < hi:
            return f"< {fmt(hi)}" if i == 0 else f"{fmt(edges[i - 1])}-{fmt(hi)}"
    return f">= {fmt(edges[-1])}"


def _bin_order(attribute: str) -> list[str]:
    edges = BINS[attribute]
    return [bin_of(attribute, edges[0] - 1)] + [bin_of(attribute, e) for e in edges]


def _stats(recs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {"n": len(recs)}
    for m in METRICS:
        v = np.array([r[m] for r in recs if r.get(m) is not None], dtype=np.float64)
        out[m] = float(v.mean()) if v.size else None
    return out


def summarize(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per model and prompt: overall means, and by every attribute's bins (numeric) or values (categorical).

    Returns:
        {"models": [...], "prompts": [...], "overall": {model: {prompt: {n, iou, bf1}}},
         "by": {attribute: {model: {prompt: {bin: {n, iou, bf1}}}}}, "bins": {attribute: [bin labels in order]}}
    """
    models = list(dict.fromkeys(r["model"] for r in records))
    prompts = list(dict.fromkeys(r["prompt"] for r in records))
    group = lambda m, p: [r for r in records if r["model"] == m and r["prompt"] == p]  # noqa: E731
    overall = {m: {p: _stats(group(m, p)) for p in prompts} for m in models}
    by: dict[str, Any] = {}
    bins: dict[str, list[str]] = {}
    for attr in (*BINS, *CATEGORICAL):
        seen = {bin_of(attr, r.get(attr)) for r in records} - {None}
        if not seen:
            continue
        order = [b for b in _bin_order(attr) if b in seen] if attr in BINS else sorted(seen)
        bins[attr] = order
        by[attr] = {m: {p: {b: _stats([r for r in group(m, p) if bin_of(attr, r.get(attr)) == b]) for b in order}
                        for p in prompts} for m in models}
    return {"models": models, "prompts": prompts, "overall": overall, "by": by, "bins": bins}


def fixed_broken(records: Sequence[dict[str, Any]], model_a: str, model_b: str, *, prompt: str = "point",
                 threshold: float = 0.5) -> dict[str, Any]:
    """How `model_b` changes `model_a`'s result on the same instances.

    Returns:
        {"n", "better" (IoU_b > IoU_a), "worse", "equal", "fixed" (a < threshold <= b), "broken"
         (b < threshold <= a), "pairs": [(iou_a, iou_b, key)]} with key = (dataset, frame index, instance id).
    """
    key = lambda r: (r["dataset"], r["frame_index"], r["instance_id"])  # noqa: E731
    a = {key(r): r["iou"] for r in records if r["model"] == model_a and r["prompt"] == prompt}
    b = {key(r): r["iou"] for r in records if r["model"] == model_b and r["prompt"] == prompt}
    both = sorted(set(a) & set(b))
    pairs = [(a[k], b[k], k) for k in both]
    return {"n": len(pairs), "better": sum(y > x for x, y, _ in pairs), "worse": sum(y < x for x, y, _ in pairs),
            "equal": sum(y == x for x, y, _ in pairs),
            "fixed": sum(x < threshold <= y for x, y, _ in pairs),
            "broken": sum(y < threshold <= x for x, y, _ in pairs), "threshold": threshold, "pairs": pairs}

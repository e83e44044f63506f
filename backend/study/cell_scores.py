"""Reading a suite cell's evaluation: its score on a domain and the paired frame bootstrap between two rows.

One definition shared by the experiment tables (`backend.study.tables`) and the study's per-domain findings
(`backend.study.findings`), so both report the same number for the same cells.
"""

from __future__ import annotations

import numpy as np

from backend.study.statistics import paired_frame_bootstrap

__all__ = ["cell_score", "cell_bootstrap", "instance_means"]


def _ds(cell: dict, domain: str) -> dict:
    ds = cell["eval"]["datasets"]
    return ds.get(domain) or next(iter(ds.values()))


def cell_score(cell: dict, domain: str, prompt: str, metric: str) -> float:
    """One cell's score on `domain` (`prompt` "point"/"box", `metric` e.g. "miou"; a fraction in [0, 1])."""
    return float(_ds(cell, domain)[prompt][metric])


def instance_means(cells: list[dict], domain: str, seeds: list[int]) -> tuple[np.ndarray, np.ndarray] | None:
    """Per-instance point IoU on `domain` averaged over `seeds`, with each instance's frame (None when a cell
    has no per-instance record or the cells disagree on the frames)."""
    recs = []
    for s in seeds:
        c = next((c for c in cells if c["seed"] == s and c["domain"] == domain), None)
        inst = _ds(c, domain).get("instances") if c else None
        if inst is None:
            return None
        recs.append(inst)
    frames = np.asarray(recs[0]["frame"])
    if any(np.asarray(r["frame"]).shape != frames.shape or not np.array_equal(r["frame"], frames) for r in recs):
        return None
    return np.mean([np.asarray(r["point_iou"], np.float64) for r in recs], axis=0), frames


def cell_bootstrap(cells_a: list[dict], cells_b: list[dict], doms: tuple[str, ...]) -> dict | None:
    """Paired frame bootstrap of a - b over the table's domains (seeds both have, per domain)."""
    parts = []
    for d in doms:
        seeds = sorted({c["seed"] for c in cells_a if c["domain"] == d}
                       & {c["seed"] for c in cells_b if c["domain"] == d})
        a, b = instance_means(cells_a, d, seeds), instance_means(cells_b, d, seeds)
        if not seeds or a is None or b is None or not np.array_equal(a[1], b[1]) or not a[0].size:
            return None
        parts.append((a[0] - b[0], a[1]))
    return paired_frame_bootstrap(parts).to_dict() if parts else None

"""How the Failures tab ranks masks without ground truth: the validated default and the alternatives.

`failure_ranking.json` (beside this module) is written by `bench/bench_signals.py` after validation: it names the
default ranking, "combined" (the logistic combination, with its coefficients) only when the bench found it better
than SAM's predicted IoU on most domains, else "predicted_iou". `rank_confidence` turns signal rows into one
confidence per mask (higher = more likely right) by any of the rankings, and `ranking_choices` lists them.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from backend.errors import ConfigError
from backend.evaluation.signal_combo import Combination
from backend.evaluation.signals import HIGHER_IS_BETTER, confidence

__all__ = ["RANKING_FILE", "default_ranking", "ranking_choices", "rank_confidence"]

RANKING_FILE = Path(__file__).resolve().parent / "failure_ranking.json"
SINGLE_MODEL = ("predicted_iou", "stability", "jitter", "depth_boundary", "depth_spread")


def _shipped(path: Path = RANKING_FILE) -> dict[str, Any]:
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError):
        return {"ranking": "predicted_iou", "combination": None}
    return d if isinstance(d, dict) else {"ranking": "predicted_iou", "combination": None}


def default_ranking(path: Path = RANKING_FILE) -> str:
    """The validated default: "combined" when the shipped file says it won its validation, else "predicted_iou"."""
    d = _shipped(path)
    return "combined" if d.get("ranking") == "combined" and d.get("combination") else "predicted_iou"


def ranking_choices(path: Path = RANKING_FILE) -> tuple[str, ...]:
    """Every ranking on offer, the validated default first (the combination only when it shipped)."""
    first = default_ranking(path)
    rest = [s for s in ("combined", *SINGLE_MODEL) if s != first and (s != "combined" or first == "combined")]
    return (first, *rest)


def rank_confidence(rows: list[dict[str, Any]], ranking: str, *, path: Path = RANKING_FILE) -> np.ndarray:
    """float[N] confidence (higher = more likely right) of each signal row by `ranking`; NaN where the signal is
    missing (it then ranks in the middle, as `precision_at_worst` treats it)."""
    if ranking == "combined":
        d = _shipped(path).get("combination")
        if not d:
            raise ConfigError("the signal combination did not ship (it did not beat predicted IoU in validation: "
                              "docs/failures.md); rank by predicted_iou or another signal")
        combo = Combination.from_dict(d)
        x = np.array([[np.nan if r.get(f) is None else float(r[f]) for f in combo.features] for r in rows],
                     np.float64).reshape(len(rows), len(combo.features))
        return combo.confidence(x)
    if ranking not in HIGHER_IS_BETTER:
        raise ConfigError(f"unknown ranking {ranking!r}; choose among {', '.join(ranking_choices(path))}")
    return confidence(ranking, [np.nan if r.get(ranking) is None else float(r[ranking]) for r in rows])

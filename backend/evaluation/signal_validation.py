"""Validate label-free signals against ground truth before they rank anything (pure: rows in, tables out).

Per domain, over the rows of every model on it: Spearman's rho of each signal (oriented "higher = more likely
right") with the true IoU, and precision@k of finding the worst 10 % of instances, each with a percentile bootstrap
CI over instances. The combination (`signal_combo`) is scored leave-one-domain-out: its score on a domain comes
from a fit on the other domains only. It "beats" SAM's predicted IoU on a domain when its rho is higher and its
precision@k is not lower; it ships as the default ranking only when it beats it on most domains.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from backend.evaluation.signal_combo import COMBINED_FEATURES, fit_combination, leave_one_domain_out, worst_labels
from backend.evaluation.signals import SIGNALS, bootstrap_ci, confidence, precision_at_worst, spearman_rho

__all__ = ["feature_matrix", "validate", "WORST_FRACTION", "BASELINE", "COMBINED"]

WORST_FRACTION = 0.10
BASELINE = "predicted_iou"
COMBINED = "combined"


def feature_matrix(rows: Sequence[dict[str, Any]], features: Sequence[str] = COMBINED_FEATURES) -> np.ndarray:
    """float[N, F] of the rows' signal values (None / missing -> NaN)."""
    return np.array([[np.nan if r.get(f) is None else float(r[f]) for f in features] for r in rows], np.float64)


def _score(conf: np.ndarray, iou: np.ndarray, n_boot: int, seed: int) -> dict[str, Any]:
    ok = np.isfinite(conf)
    rho = spearman_rho(conf, iou)
    pk = precision_at_worst(conf, iou, fraction=WORST_FRACTION)
    return {"rho": rho, "rho_ci": list(bootstrap_ci(spearman_rho, conf, iou, n_boot=n_boot, seed=seed)),
            "p_at_k": pk, "p_at_k_ci": list(bootstrap_ci(lambda c, y: precision_at_worst(c, y, fraction=WORST_FRACTION),
                                                         conf, iou, n_boot=n_boot, seed=seed)),
            "n_valid": int(ok.sum())}


def validate(rows: Sequence[dict[str, Any]], *, n_boot: int = 500, seed: int = 0, l2: float = 1.0,
             bad_fraction: float = 0.25) -> dict[str, Any]:
    """Score every signal and the leave-one-domain-out combination per domain; decide whether it ships.

    Args:
        rows: {"domain", "model", "iou", <signal>: value | None, ...} one per predicted mask with ground truth.
    Returns:
        {"domains": {domain: {"n", "k", "models", "signals": {signal: {"rho", "rho_ci", "p_at_k", "p_at_k_ci",
        "n_valid"}}, "combined_trained_on": [...], "combined_beats_baseline": bool}}, "per_model": {model:
        {signal: mean rho over domains}}, "wins", "n_domains", "ship_combination", "combination" (fitted on every
        domain; what ships when `ship_combination`)}.
    """
    if not rows:
        return {"domains": {}, "per_model": {}, "wins": 0, "n_domains": 0, "ship_combination": False,
                "combination": None}
    domains = [r["domain"] for r in rows]
    iou = np.array([r["iou"] for r in rows], np.float64)
    x = feature_matrix(rows)
    lodo = leave_one_domain_out(x, iou, domains, l2=l2, bad_fraction=bad_fraction) \
        if len(set(domains)) > 1 else {}
    dom = np.asarray(domains)
    out: dict[str, Any] = {}
    wins = 0
    for d in dict.fromkeys(domains):
        sel = dom == d
        y = iou[sel]
        sig = {s: _score(confidence(s, [np.nan if r.get(s) is None else r[s] for r, m in zip(rows, sel) if m]), y,
                         n_boot, seed) for s in SIGNALS}
        entry: dict[str, Any] = {"n": int(sel.sum()), "k": max(1, int(np.ceil(WORST_FRACTION * sel.sum()))),
                                 "models": sorted({r["model"] for r, m in zip(rows, sel) if m})}
        if d in lodo:
            combo, conf = lodo[d]
            sig[COMBINED] = _score(conf, y, n_boot, seed)
            entry["combined_trained_on"] = list(combo.trained_on)
            c, b = sig[COMBINED], sig[BASELINE]
            beats = bool(np.isfinite(c["rho"]) and (not np.isfinite(b["rho"]) or c["rho"] > b["rho"])
                         and c["p_at_k"] >= b["p_at_k"])
            entry["combined_beats_baseline"] = beats
            wins += beats
        entry["signals"] = sig
        out[d] = entry
    per_model: dict[str, dict[str, float | None]] = {}
    for m in dict.fromkeys(r["model"] for r in rows):
        per_model[m] = {}
        for s in SIGNALS:
            rhos = []
            for d in out:
                sel = [r for r in rows if r["model"] == m and r["domain"] == d]
                v = spearman_rho(confidence(s, [np.nan if r.get(s) is None else r[s] for r in sel]),
                                 np.array([r["iou"] for r in sel], np.float64))
                if np.isfinite(v):
                    rhos.append(v)
            per_model[m][s] = float(np.mean(rhos)) if rhos else None
    n_dom = len(lodo)
    combination = None
    if n_dom:
        combination = fit_combination(x, worst_labels(iou, domains, fraction=bad_fraction), l2=l2,
                                      bad_fraction=bad_fraction, trained_on=tuple(out)).to_dict()
    return {"domains": out, "per_model": per_model, "wins": wins, "n_domains": n_dom,
            "ship_combination": bool(n_dom and wins > n_dom / 2), "combination": combination,
            "worst_fraction": WORST_FRACTION, "baseline": BASELINE,
            "rule": "the combination beats predicted IoU on a domain when its Spearman rho is higher and its "
                    "precision@k of the worst 10 % is not lower (both leave-one-domain-out); it ships when it "
                    "beats it on more than half of the domains"}

"""Paired tests of the grasp outcomes that depend on the mask's outline, as one Holm family over all scenarios.

Success barely depends on the outline (the antipodal planner is forgiving: `box-only` is close to the oracle), so a
boundary improvement shows, if anywhere, in three per-trial outcomes of the first grasp:
- `grasp_offset_m`: the grasp point's distance from the target's true centroid (m; lower is better);
- `finger_on_target`: the share of finger contacts on the target (0..1; higher is better);
- `collision`: whether the robot touched a neighbour during the approach (yes/no; lower is better).

Each comparison the grasping table makes (every adapter vs the zero-shot baseline, and RepSAM vs LoRA directly) is
tested on the trials both models attempted (same seed, trial, scene and prompt): a two-sided Wilcoxon signed-rank
test of the paired differences for the two continuous outcomes, an exact McNemar test for collision. Holm runs
over every (scenario, comparison, outcome) test at once. Pure statistics over the records of the scenario reports
(`grasping.json`); nothing is rerun.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from backend.grasping.config import REFERENCE_MODELS
from backend.grasping.report import direct_pairs, mcnemar_exact, paired_trials

__all__ = ["OUTLINE_OUTCOMES", "outline_tests"]

# outcome -> (test, unit of the reported paired difference, scale from the record's unit, lower is better)
OUTLINE_OUTCOMES: dict[str, tuple[str, str, float, bool]] = {
    "grasp_offset_m": ("wilcoxon", "cm", 100.0, True),
    "finger_on_target": ("wilcoxon", "pp", 100.0, False),
    "collision": ("mcnemar", "trials", 1.0, True),
}


def _paired(records: list[dict[str, Any]], model: str, other: str, key: str,
            scenario: str) -> tuple[np.ndarray, np.ndarray]:
    """Values of `key` for the trials both models attempted and both recorded (no_target scenes left out)."""
    pairs = paired_trials(records, model, other, scenario=scenario, key=key)
    return (np.array([v[model] for v in pairs], np.float64), np.array([v[other] for v in pairs], np.float64))


def _wilcoxon(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sided Wilcoxon signed-rank p of a - b (1.0 when every difference is 0 or there is no pair)."""
    from scipy.stats import wilcoxon

    d = a - b
    if d.size == 0 or not np.any(d != 0):
        return 1.0
    return float(wilcoxon(d, zero_method="wilcox", alternative="two-sided").pvalue)


def _comparisons(report: dict[str, Any]) -> list[tuple[str, str]]:
    base = report.get("baseline")
    models = list(report.get("models", []))
    vs_base = [(m, base) for m in models if base and m != base and m not in REFERENCE_MODELS]
    return vs_base + direct_pairs(models)


def outline_tests(reports: dict[str, dict[str, Any]], *, alpha: float = 0.05) -> dict[str, Any]:
    """Test every comparison of every scenario report on the outline outcomes; Holm over all of them at once.

    Args:
        reports: scenario -> the dict of its `grasping.json` (with its per-trial "records").
        alpha: family-wise error rate.

    Returns:
        {"alpha", "note", "tests": [...]}: each test names scenario, model, vs, outcome, the test, n_pairs, the
        effect (mean_diff and median_diff: the mean and median paired difference model - vs, in cm or percentage
        points, for the Wilcoxon outcomes; the discordant counts only_model / only_other for collision), "better"
        (whether the effect favours `model`: the mean difference, or fewer collisions; None for no difference),
        the raw p, the Holm-adjusted p over the whole family and whether it survives. Outcomes missing from a
        report's records (made before they existed) are skipped.
    """
    from statsmodels.stats.multitest import multipletests

    tests: list[dict[str, Any]] = []
    for scenario in sorted(reports):
        records = [r for r in reports[scenario].get("records", []) if r.get("scenario") == scenario]
        if not records:
            continue
        for model, other in _comparisons(reports[scenario]):
            for key, (kind, unit, scale, lower_better) in OUTLINE_OUTCOMES.items():
                if not any(key in r for r in records if r["model"] == model):
                    continue
                rec: dict[str, Any] = {"scenario": scenario, "model": model, "vs": other, "outcome": key,
                                       "test": kind, "unit": unit}
                if kind == "mcnemar":
                    m = mcnemar_exact(records, model, other, scenario=scenario, outcome=key)
                    rec.update(n_pairs=m["n_pairs"], only_model=m["only_model"], only_other=m["only_other"],
                               p=m["p"], better=(m["only_model"] < m["only_other"]) == lower_better
                               if m["only_model"] != m["only_other"] else None)
                else:
                    a, b = _paired(records, model, other, key, scenario)
                    if a.size == 0:
                        continue
                    eff = float(np.mean(a - b) * scale)
                    rec.update(n_pairs=int(a.size), mean_diff=eff, median_diff=float(np.median(a - b) * scale),
                               p=_wilcoxon(a, b), better=(eff < 0) == lower_better if eff != 0 else None)
                tests.append(rec)
    if tests:
        reject, p_adj, _, _ = multipletests([t["p"] for t in tests], alpha=alpha, method="holm")
        for t, pa, rej in zip(tests, p_adj, reject):
            t.update(p_holm=float(pa), significant=bool(rej))
    return {"alpha": alpha, "tests": tests,
            "note": f"Holm over all {len(tests)} paired tests of the outline outcomes (Wilcoxon signed-rank for "
                    f"grasp offset and finger contacts, exact McNemar for collision) of the {len(reports)} scenarios"}

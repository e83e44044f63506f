"""Aggregate trial records into the paper's grasping table: rates per seed, mean +- std over seeds, a paired
t-test (over seeds) of each model against the zero-shot baseline with Holm correction, and beside it an exact
McNemar test on the trials both models attempted (every trial is paired: same scene, same prompt), with its
discordant counts; RepSAM rows are also compared with LoRA directly. The Holm family across scenarios is
`backend.grasping.family`.

Pure apart from `write_report` (atomic JSON / markdown writes).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from backend.atomic import atomic_write_text
from backend.grasping.config import REFERENCE_MODELS

__all__ = ["METRICS", "ModelRow", "GraspReport", "aggregate", "markdown_table", "write_report"]

# name -> (column title, shown as a percentage). Aggregates (per_seed / mean / std) hold each metric in the unit its
# column shows: grasp_offset_m is per trial in metres (the records) but aggregated in cm (`_value`).
METRICS: dict[str, tuple[str, bool]] = {
    "success": ("Success", True),
    "collision": ("Collision", True),
    "slip": ("Slip", True),
    "regrasp": ("Regrasp", True),
    "regrasps": ("Regrasps / trial", False),
    "time_s": ("Time / grasp (s)", False),
    "iou": ("Mask IoU", False),
    "grasp_offset_m": ("Grasp-centroid offset (cm)", False),
    "finger_on_target": ("Finger contacts on target", True),
}


def _value(rec: dict[str, Any], name: str) -> float:
    if name == "regrasp":
        return float(rec["regrasps"] > 0)
    if name == "time_s":
        return float(rec["planning_s"] + rec["execution_s"] + rec["render_s"] + rec["segmentation_s"])
    v = rec.get(name)  # records written before a metric existed lack it
    if v is None:
        return float("nan")
    return 100.0 * float(v) if name == "grasp_offset_m" else float(v)


@dataclass
class ModelRow:
    """One row: per-seed means of every metric, their mean and std over seeds, and the test vs the baseline."""

    model: str
    n_trials: int
    per_seed: dict[str, list[float]]  # metric -> one value per seed (seed order of the report)
    mean: dict[str, float]
    std: dict[str, float]
    reference: bool  # oracle / box-only
    test: dict[str, Any] | None = None  # paired t-test of success vs the baseline (None for baseline/references)
    n_no_target: int = 0  # trials whose scene had no graspable target: recorded, left out of every rate
    mcnemar: dict[str, Any] | None = None  # exact McNemar of success vs the baseline on paired trials
    vs: dict[str, dict[str, Any]] = field(default_factory=dict)  # other model -> McNemar (e.g. RepSAM vs LoRA)

    def to_dict(self) -> dict[str, Any]:
        return {"model": self.model, "n_trials": self.n_trials, "n_no_target": self.n_no_target,
                "per_seed": self.per_seed, "mean": self.mean, "std": self.std, "reference": self.reference,
                "test": self.test, "mcnemar": self.mcnemar, "vs": self.vs}


@dataclass
class GraspReport:
    """Everything `grasping.json` holds: the run's settings, one record per trial and the aggregated rows."""

    scenario: str
    models: list[str]
    seeds: list[int]
    trials: int
    baseline: str | None
    rows: list[ModelRow]
    records: list[dict[str, Any]] = field(default_factory=list)
    config: dict[str, Any] = field(default_factory=dict)
    complete: bool = True  # every (model, seed, trial) has a record

    def row(self, model: str) -> ModelRow:
        return next(r for r in self.rows if r.model == model)

    def to_dict(self) -> dict[str, Any]:
        return {"scenario": self.scenario, "models": self.models, "seeds": self.seeds, "trials": self.trials,
                "baseline": self.baseline, "complete": self.complete, "config": self.config,
                "aggregates": [r.to_dict() for r in self.rows], "records": self.records}

    def markdown(self) -> str:
        return markdown_table(self)


def _finite_mean(x: list[float]) -> float:
    a = np.asarray(x, np.float64)
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else float("nan")


def paired_trials(records: list[dict[str, Any]], model: str, other: str, *, scenario: str,
                  key: str) -> list[dict[str, Any]]:
    """{model: value, other: value} of record field `key` for every trial of `scenario` both models recorded it on
    (same seed and trial; scenes without a graspable target and missing values left out), in (seed, trial) order."""
    by: dict[tuple[int, int], dict[str, Any]] = {}
    for r in records:
        if (r.get("scenario") == scenario and r.get("failure") != "no_target" and r["model"] in (model, other)
                and r.get(key) is not None):
            by.setdefault((r["seed"], r["trial"]), {})[r["model"]] = r[key]
    return [v for _, v in sorted(by.items()) if len(v) == 2]


def mcnemar_exact(records: list[dict[str, Any]], model: str, other: str, *, scenario: str,
                  outcome: str = "success") -> dict[str, Any]:
    """Exact McNemar test of `model` vs `other` on a yes/no `outcome` of the records (success; or e.g. collision),
    over the trials both attempted (same seed and trial; scenes without a graspable target left out).

    Returns:
        {"vs", "n_pairs", "both", "neither", "only_model" (b), "only_other" (c), "p"} with p the two-sided exact
        binomial p of b vs c (1.0 when there is no discordant pair).
    """
    from statsmodels.stats.contingency_tables import mcnemar

    pairs = [{k: bool(v) for k, v in pr.items()}
             for pr in paired_trials(records, model, other, scenario=scenario, key=outcome)]
    both = sum(v[model] and v[other] for v in pairs)
    only_m = sum(v[model] and not v[other] for v in pairs)
    only_o = sum(v[other] and not v[model] for v in pairs)
    neither = len(pairs) - both - only_m - only_o
    p = 1.0 if only_m + only_o == 0 else float(mcnemar([[both, only_m], [only_o, neither]], exact=True).pvalue)
    return {"vs": other, "n_pairs": len(pairs), "both": both, "neither": neither, "only_model": only_m,
            "only_other": only_o, "p": p}


def direct_pairs(models: list[str]) -> list[tuple[str, str]]:
    """(RepSAM-like, LoRA-like) model pairs compared directly: every model whose name says repsam against every
    one whose name says lora (a row name or an adapter path)."""
    low = {m: m.lower() for m in models}
    return [(a, b) for a in models if "repsam" in low[a] for b in models if "lora" in low[b] and "repsam" not in low[b]]


def aggregate(records: list[dict[str, Any]], *, scenario: str, models: list[str], seeds: list[int], trials: int,
              config: dict[str, Any] | None = None, alpha: float = 0.05) -> GraspReport:
    """Build the report from trial records (dicts of `TrialResult.to_dict()`).

    Rates are computed per seed over its trials, then averaged over seeds (std with ddof=1; 0 for one seed).
    Trials whose scene offered no graspable target (failure "no_target": decided before any model runs, the same
    for every row) are counted but left out of every rate, since they say nothing about the model.
    Each non-reference model other than the baseline is tested on success against the baseline with a paired
    t-test over seeds (`backend.study.statistics.paired_ttest`), Holm-corrected as one family; with fewer than
    two seeds p is None.
    """
    from backend.study.statistics import holm, paired_ttest

    baseline = next((m for m in models if m not in REFERENCE_MODELS), None)
    by_key = {(r["model"], r["seed"], r["trial"]): r for r in records if r.get("scenario") == scenario}
    rows: list[ModelRow] = []
    complete = True
    for m in models:
        per_seed: dict[str, list[float]] = {k: [] for k in METRICS}
        n = n_none = 0
        for s in seeds:
            recs = [by_key[(m, s, t)] for t in range(trials) if (m, s, t) in by_key]
            complete &= len(recs) == trials
            n += len(recs)
            n_none += sum(r.get("failure") == "no_target" for r in recs)
            recs = [r for r in recs if r.get("failure") != "no_target"]
            for k in METRICS:
                per_seed[k].append(_finite_mean([_value(r, k) for r in recs]) if recs else float("nan"))
        mean = {k: _finite_mean(v) for k, v in per_seed.items()}
        std = {}
        for k, v in per_seed.items():
            a = np.asarray(v, np.float64)
            a = a[np.isfinite(a)]
            std[k] = float(a.std(ddof=1)) if a.size > 1 else 0.0
        rows.append(ModelRow(m, n, per_seed, mean, std, m in REFERENCE_MODELS, n_no_target=n_none))
    if baseline is not None:
        base = next(r for r in rows if r.model == baseline)
        tested = [r for r in rows if not r.reference and r.model != baseline]
        results = []
        for r in tested:
            a, b = np.asarray(r.per_seed["success"]), np.asarray(base.per_seed["success"])
            ok = np.isfinite(a) & np.isfinite(b)
            if ok.sum() >= 2:
                t = paired_ttest(a[ok], b[ok], name=f"{r.model} vs {baseline}")
                results.append((r, t))
            else:
                r.test = {"vs": baseline, "diff": _finite_mean(list(a - b)), "t": None, "p": None, "p_holm": None,
                          "significant": None, "n_seeds": int(ok.sum())}
        if results:
            reject, p_adj = holm([t.p for _, t in results], alpha=alpha)
            for (r, t), pa, rej in zip(results, p_adj, reject):
                r.test = {"vs": baseline, "diff": t.diff.mean, "ci": [t.diff.low, t.diff.high],
                          "t": t.t if math.isfinite(t.t) else None, "p": t.p, "p_holm": float(pa),
                          "significant": bool(rej), "n_seeds": int(t.diff.n)}
        for r in tested:
            r.mcnemar = mcnemar_exact(records, r.model, baseline, scenario=scenario)
    for a, b in direct_pairs(list(models)):
        row = next(r for r in rows if r.model == a)
        row.vs[b] = mcnemar_exact(records, a, b, scenario=scenario)
    return GraspReport(scenario, list(models), list(seeds), int(trials), baseline, rows, list(records),
                       dict(config or {}), complete)


def _cell(row: ModelRow, k: str) -> str:
    m, s = row.mean[k], row.std[k]
    if not math.isfinite(m):
        return "-"
    pct = METRICS[k][1]
    return f"{100 * m:.1f} ± {100 * s:.1f}" if pct else f"{m:.2f} ± {s:.2f}"


def markdown_table(report: GraspReport) -> str:
    """The paper-style markdown table (rates in %, mean ± std over seeds, Δ success and Holm p vs baseline)."""
    cols = ["Model"] + [METRICS[k][0] + (" (%)" if METRICS[k][1] else "") for k in METRICS] + \
        [f"Δ success vs {report.baseline or '-'} (pp)", "p (Holm, this scenario)", "McNemar b / c, p"]
    lines = [f"Grasping, scenario `{report.scenario}`: {len(report.seeds)} seeds x {report.trials} trials"
             + ("" if report.complete else " (INCOMPLETE: some trials missing)")
             + (f"; {report.rows[0].n_no_target} scenes without a graspable target are left out of every row"
                if report.rows and report.rows[0].n_no_target else ""), "",
             "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in report.rows:
        name = f"{r.model} (reference)" if r.reference else (f"{r.model} (baseline)" if r.model == report.baseline
                                                              else r.model)
        delta = p = "-"
        if r.test is not None:
            if r.test.get("diff") is not None and math.isfinite(r.test["diff"]):
                delta = f"{100 * r.test['diff']:+.1f}"
            if r.test.get("p_holm") is not None:
                p = f"{r.test['p_holm']:.3g}" + (" *" if r.test.get("significant") else "")
        mc = "-" if r.mcnemar is None else \
            f"{r.mcnemar['only_model']} / {r.mcnemar['only_other']}, {r.mcnemar['p']:.3g}"
        lines.append("| " + " | ".join([name] + [_cell(r, k) for k in METRICS] + [delta, p, mc]) + " |")
    lines += ["", "Success: target lifted 15 cm and held 2 s. Collision: the robot touched a non-target object "
              "during approach. Slip: the target moved > 1 cm in the hand during lift/hold. Regrasp: a trial "
              "needed more than one attempt (at most 2 regrasps). * = significant at 0.05 after Holm within this "
              "scenario; the table over all scenarios is corrected as one family (family.md). McNemar: exact test "
              "on the trials both models attempted; b = trials only this model succeeded, c = only the baseline."]
    for r in report.rows:
        for other, m in r.vs.items():
            lines.append(f"Direct: {r.model} vs {other}: {m['only_model']} trials only {r.model}, {m['only_other']} "
                         f"only {other}, of {m['n_pairs']} paired; McNemar p = {m['p']:.3g} (uncorrected here).")
    ids = {r["model"]: r["model_id"] for r in report.records if r.get("model_id") and r["model_id"] != r["model"]}
    if ids:
        lines += ["", "Weights: " + "; ".join(f"`{m}` = {ids[m]}" for m in report.models if m in ids) + "."]
    return "\n".join(lines) + "\n"


def write_report(report: GraspReport, out_dir: str | os.PathLike[str]) -> tuple[Path, Path]:
    """Write `grasping.json` (records + aggregates) and `grasping.md` (the table) into `out_dir`."""
    out = Path(out_dir)
    j, m = out / "grasping.json", out / "grasping.md"
    atomic_write_text(j, json.dumps(_clean(report.to_dict()), indent=1, allow_nan=False))
    atomic_write_text(m, report.markdown())
    return j, m


def _clean(o: Any) -> Any:
    """JSON-ready copy: numpy scalars to Python, NaN / inf to None."""
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o

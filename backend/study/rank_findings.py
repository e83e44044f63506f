"""What study round two shows (bench/results/experiments/study2/PLAN.md): its pre-registered questions per domain,
each with a paired effect size, a paired CI, the minimum detectable effect, and a verdict the docs may repeat.

Family F1 (rank allocation): every (question, domain) whose two sides differ; a paired t-test over the seeds both
sides completed, Holm over the family; beside it a paired frame bootstrap (its own Holm). A side may be several rows
(the three shuffled plans): per seed their scores are averaged, per instance their IoUs. Identical per-seed scores
(exact equality) are the same adapter, left out of the family ("untested").

Family F2 (edge loss): one pre-specified linear trend test over the edge-loss weights (per seed the least-squares
slope of point mIoU on lambda, a one-sample t-test of the slopes), and beside it each lambda against 0.5, Holm over
those.

Verdicts: supported (Holm-significant, a > b), reversed (Holm-significant, a < b), not supported (with the minimum
detectable effect at alpha / m and 80 % power: what the study could have seen), untested (same adapter or missing).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from backend.study.cell_scores import cell_score, instance_means
from backend.study.statistics import (holm, holm_family, linear_trend_test, min_detectable_effect,
                                         paired_effect_size, paired_frame_bootstrap, paired_ttest)
from backend.study.suite import CALIBRATED_ROW, CONTROL, LAMBDAS2, LORA_ROW, PAPER_ROW, SHUFFLES

__all__ = ["QUESTIONS2", "rank_findings", "edge_trend", "rank_findings_markdown", "study2_report", "study2_markdown",
           "POWER"]

POWER = 0.8  # the power the minimum detectable effect is stated at
SHUFFLED = tuple(f"paper ranks shuffled {k}" for k in SHUFFLES)
# (key, rows of side a, rows of side b, what "a beats b" would mean)
QUESTIONS2: tuple[tuple[str, tuple[str, ...], tuple[str, ...], str], ...] = (
    ("control", (LORA_ROW,), (CONTROL,), "encoder adaptation (LoRA r 8) beats training the mask decoder alone"),
    ("paper_vs_budget", (PAPER_ROW,), ("LoRA at paper-rule budget",),
     "the paper's rule beats uniform LoRA at the plan's own budget (equal budget)"),
    ("paper_vs_lora8", (PAPER_ROW,), (LORA_ROW,), "the paper's rule beats uniform LoRA r 8 (the paper's claim as "
                                                  "stated, at the plan's own budget)"),
    ("calibrated_vs_budget", (CALIBRATED_ROW,), ("LoRA at calibrated-rule budget",),
     "the calibrated rule beats uniform LoRA at its plan's budget (equal budget)"),
    ("order_inverted", (PAPER_ROW,), ("paper ranks inverted",),
     "the paper plan's ordering beats the same ranks inverted over depth (equal budget)"),
    ("order_shuffled", (PAPER_ROW,), SHUFFLED,
     "the paper plan's ordering beats the same ranks shuffled (mean of three permutations; equal budget)"),
    ("proportional_vs_lora8", ("ranks: proportional",), (LORA_ROW,),
     "the proportional plan (r ∝ shift beyond the floor) beats uniform LoRA r 8 at LoRA r 8's budget"),
)


def _side(cells: list[dict[str, Any]], rows: tuple[str, ...], domain: str) -> dict[int, list[dict[str, Any]]]:
    """seed -> the side's cells on `domain`, for the seeds where every row of the side has one."""
    by_row = [{c["seed"]: c for c in cells if c["variant"] == r and c["domain"] == domain} for r in rows]
    seeds = set.intersection(*(set(b) for b in by_row)) if by_row else set()
    return {s: [b[s] for b in by_row] for s in sorted(seeds)}


def _params(side: dict[int, list[dict[str, Any]]]) -> dict[str, int]:
    """Trainable parameters of a side's first row (every part: encoder, decoder, depth branch, total)."""
    t = next(iter(side.values()))[0]["trainable"]
    return {k: int(t.get(k, 0)) for k in ("encoder", "decoder", "depth", "total")}


def _bootstrap(sa: dict[int, list[dict]], sb: dict[int, list[dict]], seeds: list[int], domain: str) -> dict | None:
    parts = []
    for side in (sa, sb):
        rows = len(next(iter(side.values())))
        per_row = [instance_means([side[s][i] for s in seeds], domain, seeds) for i in range(rows)]
        if any(p is None for p in per_row) or any(not np.array_equal(p[1], per_row[0][1]) for p in per_row):
            return None
        parts.append((np.mean([p[0] for p in per_row], axis=0), per_row[0][1]))
    (a, fa), (b, fb) = parts
    if not np.array_equal(fa, fb) or not a.size:
        return None
    return paired_frame_bootstrap([(a - b, fa)]).to_dict()


def _pair(cells: list[dict[str, Any]], a: tuple[str, ...], b: tuple[str, ...], domain: str) -> dict[str, Any] | None:
    sa, sb = _side(cells, a, domain), _side(cells, b, domain)
    if not sa or not sb:
        return None
    seeds = sorted(set(sa) & set(sb))
    rec: dict[str, Any] = {"domain": domain, "a": list(a), "b": list(b), "seeds": seeds, "params_a": _params(sa),
                           "params_b": _params(sb)}
    va = np.array([np.mean([cell_score(c, domain, "point", "miou") for c in sa[s]]) for s in seeds])
    vb = np.array([np.mean([cell_score(c, domain, "point", "miou") for c in sb[s]]) for s in seeds])
    rec.update({"mean_a": float(va.mean()) if seeds else None, "mean_b": float(vb.mean()) if seeds else None,
                "identical": bool(seeds) and bool(np.all(va == vb))})
    if len(seeds) < 2 or rec["identical"]:
        return rec
    t = paired_ttest(va, vb, name=f"{'+'.join(a)} vs {'+'.join(b)} on {domain}")
    d = va - vb
    rec.update({"diff": t.diff.to_dict(), "t": t.t, "p": t.p, "d_z": paired_effect_size(va, vb),
                "sd_diff": float(d.std(ddof=1)), "wins": int(np.sum(d > 0)), "losses": int(np.sum(d < 0)),
                "bootstrap": _bootstrap(sa, sb, seeds, domain)})
    return rec


def _verdict(r: dict[str, Any]) -> str:
    if r["identical"]:
        return "untested"
    if "p_holm" not in r:
        return "pending"
    if r["significant"]:
        return "supported" if r["diff"]["mean"] > 0 else "reversed"
    return "not supported"


def rank_findings(cells: list[dict[str, Any]], domains: tuple[str, ...] | list[str], *, alpha: float = 0.05,
                  expected: dict[str, int] | None = None) -> dict[str, Any]:
    """Family F1 of study2: every question of `QUESTIONS2` on every domain, Holm over the family.

    Args:
        cells: the suite's cell records (one base weights); domains: the main domains.
        expected: domain -> the number of seeds the plan runs there (a comparison with fewer is "interim").

    Returns:
        JSON-ready {"questions": [{key, a, b, text, per_domain: [record]}], "family_size", "alpha", "power", "rule"}.
        A record: domain, a, b (row lists), seeds, params_a / params_b ({encoder, decoder, depth, total}), mean_a /
        mean_b, identical; where tested: diff {mean, low, high, std, n} of a - b (point mIoU, a fraction), t, p,
        p_holm, significant, d_z, sd_diff, wins / losses (seeds), mde (at alpha / family size, power POWER),
        mde_unadjusted (at alpha), bootstrap {mean, low, high, p, p_holm, significant} or None; verdict; interim.
    """
    questions = []
    for key, a, b, text in QUESTIONS2:
        recs = [r for d in domains if (r := _pair(cells, a, b, d)) is not None]
        questions.append({"key": key, "a": list(a), "b": list(b), "text": text, "per_domain": recs})
    tested = [r for q in questions for r in q["per_domain"] if "p" in r]
    m = max(1, len(tested))
    holm_family(tested, alpha=alpha)
    for r in tested:
        n = len(r["seeds"])
        r.update({"mde": min_detectable_effect(r["sd_diff"], n, alpha=alpha / m, power=POWER),
                  "mde_unadjusted": min_detectable_effect(r["sd_diff"], n, alpha=alpha, power=POWER)})
    for q in questions:
        for r in q["per_domain"]:
            r["verdict"] = _verdict(r)
            r["interim"] = bool(expected) and len(r["seeds"]) < expected.get(r["domain"], 0)
    return {"questions": questions, "family_size": len(tested), "alpha": alpha, "power": POWER,
            "rule": "per domain: paired t-test over the seeds both sides completed (a side of several rows: their "
                    "mean per seed); Holm–Bonferroni over every (question, domain) whose sides differ; identical "
                    "per-seed scores = the same adapter (untested); beside it a paired frame bootstrap (10,000 "
                    "resamples, its own Holm); MDE: the true difference a paired t-test at alpha / family size "
                    f"detects with {POWER:.0%} power given the observed sd of the differences"}


def edge_trend(cells: list[dict[str, Any]], domain: str, *, lambdas: tuple[float, ...] = LAMBDAS2,
               alpha: float = 0.05, rows: dict[float, str] | None = None) -> dict[str, Any] | None:
    """Family F2: the pre-specified linear trend of point mIoU over the edge-loss weight on `domain` (the rows
    "paper rule + depth, lambda=<l>", or `rows` {lambda: row label}), over the seeds every lambda completed; and
    each lambda against 0.5 (Holm)."""
    rows = rows or {lam: f"paper rule + depth, lambda={lam:g}" for lam in lambdas}
    lambdas = tuple(sorted(rows))
    per = {lam: {c["seed"]: cell_score(c, domain, "point", "miou") for c in cells
                 if c["variant"] == r and c["domain"] == domain} for lam, r in rows.items()}
    seeds = sorted(set.intersection(*(set(v) for v in per.values())))
    if len(seeds) < 2:
        return None
    y = np.array([[per[lam][s] for lam in lambdas] for s in seeds])
    tr = linear_trend_test(lambdas, y)
    pairs = []
    if 0.5 in lambdas:
        for lam in lambdas:
            if lam != 0.5:
                t = paired_ttest(y[:, lambdas.index(lam)], y[:, lambdas.index(0.5)], name=f"lambda {lam:g} vs 0.5")
                pairs.append({"lambda": lam, "diff": t.diff.to_dict(), "p": t.p})
        reject, p_adj = holm([p["p"] for p in pairs], alpha=alpha)
        for p, rej, pa in zip(pairs, reject, p_adj):
            p["p_holm"], p["significant"] = float(pa), bool(rej)
    return {"domain": domain, "lambdas": list(lambdas), "seeds": seeds, "means": y.mean(axis=0).tolist(),
            "trend": tr.to_dict(), "significant": bool(tr.p < alpha), "alpha": alpha, "pairwise_vs_0.5": pairs,
            "rule": "per seed the least-squares slope of point mIoU on lambda; a two-sided one-sample t-test of the "
                    "slopes against 0; beside it each lambda vs 0.5, Holm over those"}


def _side_name(rows: list[str]) -> str:
    return rows[0] if len(rows) == 1 else f"mean of {len(rows)} shuffles"


def rank_findings_markdown(f: dict[str, Any], trend: dict[str, Any] | None = None,
                           plans: dict[str, dict[str, Any]] | None = None) -> list[str]:
    """F1 as a per-domain table with verdicts (and F2, and each rule's plan per domain), as markdown lines."""
    lines = []
    if plans:
        lines += ["Rank plans per domain (blocks 0 → 11) and their encoder budgets (LoRA r 8: "
                  f"{next(iter(plans.values())).get('lora8_budget', 73728):,}):", "",
                  "| domain | shifted blocks | paper rule | budget | calibrated rule | budget | proportional |",
                  "|---|---|---|---|---|---|---|"]
        for d, p in plans.items():
            lines.append(f"| {d} | {p['shifted']} | {p['paper']} | {p['budgets'].get('paper', 0):,} | "
                         f"{p['calibrated']} | {p['budgets'].get('calibrated', 0):,} | {p['proportional']} |")
        lines.append("")
        floors = [(d, p) for d, p in plans.items() if p.get("target_floor") and p.get("source_floor")]
        if floors:
            lines += ["Same-domain floors (mean domain CKA over blocks): the source floor (two natural halves) beside "
                      "the target floor (two scene-disjoint halves of the train split); a target floor below the "
                      "source floor means the target's frames are correlated within scenes:", ""]
            lines += [f"- {d}: source floor {np.mean(p['source_floor']):.3f}, target floor "
                      f"{np.mean(p['target_floor']):.3f} (lowest block {int(np.argmin(p['target_floor']))}: "
                      f"{min(p['target_floor']):.3f}); ρ {np.mean(list(p['rho'].values())):.3f}" for d, p in floors]
            lines.append("")
    lines += [f"Each question per domain ({f['rule']}; family of {f['family_size']}, alpha {f['alpha']}):", "",
              "| question | domain | seeds | verdict | Δ (points) | 95% CI | d_z | wins/losses | Holm p | MDE "
              "(points) | frame bootstrap 95% CI | trainable a / b (total) |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for q in f["questions"]:
        for r in q["per_domain"]:
            d, b = r.get("diff"), r.get("bootstrap")
            verdict = r["verdict"] + (" (interim)" if r.get("interim") else "")
            lines.append("| " + " | ".join([
                f"{_side_name(r['a'])} − {_side_name(r['b'])}", r["domain"], str(len(r["seeds"])), verdict,
                f"{100 * d['mean']:+.2f}" if d else ("0 (same adapter)" if r["identical"] else "–"),
                f"[{100 * d['low']:+.2f}, {100 * d['high']:+.2f}]" if d else "–",
                f"{r['d_z']:+.2f}" if r.get("d_z") is not None else "–",
                f"{r['wins']}/{r['losses']}" if d else "–",
                (f"{r['p_holm']:.3g}" + (" *" if r["significant"] else "")) if "p_holm" in r else "–",
                f"±{100 * r['mde']:.2f}" if r.get("mde") is not None else "–",
                f"[{100 * b['low']:+.2f}, {100 * b['high']:+.2f}]" if b else "–",
                f"{r['params_a']['total']:,} / {r['params_b']['total']:,}"]) + " |")
    if trend:
        tr = trend["trend"]
        lines += ["", f"Edge-loss trend on {trend['domain']} ({trend['rule']}; {len(trend['seeds'])} seeds): point mIoU "
                  + ", ".join(f"λ {lam:g}: {100 * m:.1f}" for lam, m in zip(trend["lambdas"], trend["means"]))
                  + f"; slope {100 * tr['slope']['mean']:+.2f} points per unit λ, 95% CI [{100 * tr['slope']['low']:+.2f}, "
                    f"{100 * tr['slope']['high']:+.2f}], p {tr['p']:.3g}"
                  + (" (significant)." if trend["significant"] else " (not significant).")]
    return lines


def _plans(out, domains) -> dict[str, dict[str, Any]]:
    """Each domain's rank plans and budgets as the cells used them (<out>/cka/<domain>.json), with the CKA's seeds."""
    import json
    from pathlib import Path

    res = {}
    for d in domains:
        path = Path(out) / "cka" / f"{d}.json"
        if not path.exists():
            continue
        c = json.loads(path.read_text())
        plan = lambda k: [int(c["plans"][k][str(b)]) for b in range(len(c["shapes"]))] \
            if k in c["plans"] else None  # noqa: E731 - JSON keys are strings
        cfg = (c.get("report") or {}).get("config") or {}
        tf_path = Path(out) / "cka" / f"{d}__target_floor.json"
        tf = json.loads(tf_path.read_text()) if tf_path.exists() else None
        floor = [ls.get("floor") for ls in (c.get("report") or {}).get("layers", [])]
        res[d] = {"target_floor": None if tf is None else [tf["rho"][str(b)] for b in range(len(c["shapes"]))],
                  "source_floor": floor if floor and None not in floor else None, "shifted": c.get("shifted"), "paper": plan("paper"), "calibrated": plan("calibrated"),
                  "proportional": plan("proportional"), "budgets": c.get("budgets", {}),
                  "lora8_budget": 8 * sum(i + o for blk in c["shapes"] for i, o in blk),
                  "independent_seeds": cfg.get("independent_seeds"), "rho": c.get("rho")}
    return res


def study2_report(cells: list[dict[str, Any]], suite, out) -> dict[str, Any]:
    """Everything the study2 tables say beyond the generic tables: progress, F1, F2 and the plans per domain."""
    from backend.study.suite import domain_seeds, suite_cells

    want = {(v.label, d, s) for v, d, s in suite_cells(suite)}
    done = {(c["variant"], c["domain"], c["seed"]) for c in cells} & want
    expected = {d: len(domain_seeds(suite, d)) for d in suite.domains}
    trend = edge_trend(cells, suite.ablation_domains[0]) if suite.ablation_domains else None
    rep = {"cells_done": len(done), "cells_total": len(want), "complete": len(done) == len(want),
           "findings": rank_findings(cells, suite.domains, expected=expected), "trend": trend,
           "plans": _plans(out, suite.domains)}
    rep["markdown"] = study2_markdown(rep)  # what reports print as is (they read JSON, not this module)
    return rep


def study2_markdown(report: dict[str, Any]) -> list[str]:
    """The study2 report as markdown lines, headed by its progress (interim until every cell has landed)."""
    head = (f"**Complete: {report['cells_done']} of {report['cells_total']} cells.**" if report["complete"] else
            f"**Interim: {report['cells_done']} of {report['cells_total']} cells have landed; no verdict below is final "
            "(PLAN.md: the analysis is made once every cell has run).**")
    return [head, "", *rank_findings_markdown(report["findings"], report["trend"], report["plans"])]

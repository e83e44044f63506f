"""What a study shows: its questions tested per domain, with the budgets they are compared at.

The study's main table averages every row over its domains and tests the reference against each other row. That
average hides the two things the rank-allocation question needs:
- where the calibrated CKA finds no block-wise shift, the regimes plan is uniform, so RepSAM-RGB, its inverted
  and its shuffled controls are the very adapter LoRA r 8 is (difference exactly 0), and averaging those domains
  in dilutes the one domain where the plans differ;
- the regimes plan (16 / 8 / 4 by regime) is not budget-matched to LoRA r 8, so "RepSAM-RGB beats LoRA" on a
  domain where its plan has more parameters is not an equal-budget result. The equal-budget comparisons are the
  plan against uniform LoRA matched to its budget and against the same rank multiset inverted and shuffled, and
  the proportional plan (scaled to LoRA r 8's budget) against LoRA r 8.

`study_findings` therefore tests each question per domain: a paired t-test over the seeds both rows completed
and a paired frame bootstrap on that domain's test frames, Holm–Bonferroni over the whole family (every question
on every domain where the two rows differ), and records each side's exact encoder parameters. A pair whose
per-seed scores are identical is recorded as the same adapter and left out of the family. Each question gets a
plain statement built from those numbers (no hand-written result).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from backend.study.cell_scores import cell_bootstrap, cell_score
from backend.study.statistics import holm_family, paired_effect_size, paired_ttest

__all__ = ["QUESTIONS", "study_findings", "findings_markdown"]

# (key, row a, row b, what "a beats b" would mean). Row labels as `backend.study.suite.variants(design="study")`
# names them.
QUESTIONS: tuple[tuple[str, str, str, str], ...] = (
    ("control", "LoRA r 8", "decoder-only",
     "encoder adaptation (LoRA r 8) beats training the mask decoder alone (the positive control)"),
    ("plan_vs_uniform", "repsam-rgb", "LoRA r 8",
     "the CKA regimes plan (RepSAM-RGB) beats uniform LoRA r 8 (the paper's claim)"),
    ("plan_vs_uniform_budget", "repsam-rgb", "LoRA at plan budget",
     "the CKA regimes plan beats uniform LoRA at the plan's own budget (equal budget)"),
    ("proportional_vs_uniform", "ranks: proportional", "LoRA r 8",
     "the proportional plan (r ∝ 1 − ρ, Theorem 1) beats uniform LoRA r 8 at LoRA r 8's budget"),
    ("order_inverted", "repsam-rgb", "ranks: inverted",
     "the CKA ordering beats the same ranks inverted (equal budget)"),
    ("order_shuffled", "repsam-rgb", "ranks: shuffled",
     "the CKA ordering beats the same ranks shuffled (equal budget)"),
)


def _pair(cells: list[dict[str, Any]], a: str, b: str, domain: str) -> dict[str, Any] | None:
    """The record of one question on one domain (None when either row has no cell there)."""
    ca = {c["seed"]: c for c in cells if c["variant"] == a and c["domain"] == domain}
    cb = {c["seed"]: c for c in cells if c["variant"] == b and c["domain"] == domain}
    if not ca or not cb:
        return None
    seeds = sorted(set(ca) & set(cb))
    rec: dict[str, Any] = {"domain": domain, "a": a, "b": b, "seeds": seeds,
                           "params_a": int(next(iter(ca.values()))["trainable"]["encoder"]),
                           "params_b": int(next(iter(cb.values()))["trainable"]["encoder"]),
                           "n_a": len(ca), "n_b": len(cb)}
    rec["equal_budget"] = rec["params_a"] == rec["params_b"]
    va = np.array([cell_score(ca[s], domain, "point", "miou") for s in seeds])
    vb = np.array([cell_score(cb[s], domain, "point", "miou") for s in seeds])
    rec["mean_a"] = float(va.mean()) if seeds else None
    rec["mean_b"] = float(vb.mean()) if seeds else None
    rec["identical"] = bool(seeds) and bool(np.all(va == vb))
    if len(seeds) < 2 or rec["identical"]:
        return rec
    t = paired_ttest(va, vb, name=f"{a} vs {b} on {domain}")
    boot = cell_bootstrap(list(ca.values()), list(cb.values()), (domain,))
    # the paired effect size (mean / sd of the per-seed differences): the rows share each seed's offsets, so the
    # gain is read against the spread of the differences, not against either row's own spread over seeds
    rec.update({"diff": t.diff.to_dict(), "t": t.t, "p": t.p, "bootstrap": boot, "d_z": paired_effect_size(va, vb),
                "wins": int(np.sum(va > vb)), "losses": int(np.sum(va < vb))})
    return rec


def _statement(text: str, recs: list[dict[str, Any]]) -> str:
    """One sentence per question from its per-domain records."""
    if not recs:
        return f"{text[0].upper()}{text[1:]}: not measured yet."
    parts = []
    for r in recs:
        budget = "" if r["equal_budget"] or not r["params_b"] else \
            f", at {r['params_a'] / r['params_b']:.2f}× the encoder parameters ({r['params_a']:,} vs {r['params_b']:,})"
        if r["identical"]:
            n = len(r["seeds"])
            parts.append(f"{r['domain']}: the same adapter (identical scores in {n} seed{'s' if n > 1 else ''})")
        elif "p_holm" not in r:
            parts.append(f"{r['domain']}: pending ({len(r['seeds'])} paired seed(s))")
        else:
            d = r["diff"]
            verdict = ("holds" if d["mean"] > 0 else "reversed") if r["significant"] else "not shown"
            n = len(r["seeds"])
            seeds = f"{n} seeds" if r.get("d_z") is None else \
                f"paired d_z {r['d_z']:+.1f}, higher in {r['wins']} of {n} seeds"
            parts.append(f"{r['domain']}: {verdict} (Δ {100 * d['mean']:+.2f} points, paired 95% CI "
                         f"[{100 * d['low']:+.2f}, {100 * d['high']:+.2f}], {seeds}, Holm p {r['p_holm']:.3g}"
                         f"{budget})")
    return f"{text[0].upper()}{text[1:]}: " + "; ".join(parts) + "."


def study_findings(cells: list[dict[str, Any]], domains: tuple[str, ...] | list[str], *, alpha: float = 0.05
                   ) -> dict[str, Any]:
    """Every question of `QUESTIONS` on every domain, Holm over the family.

    Args:
        cells: cell records of one suite (one base weights), as `backend.study.tables.load_cells` gives them.
        domains: the domains to test on (the study's main domains).

    Returns:
        JSON-ready {"questions": [{key, a, b, text, per_domain: [record], statement}], "family_size", "alpha",
        "rule", "markdown" (the lines of `findings_markdown`)}. A record: domain, a, b, seeds (paired), params_a / params_b (exact encoder parameters),
        equal_budget, mean_a / mean_b (point mIoU), identical; where tested, diff {mean, low, high, ...} of a - b,
        t, p, p_holm, significant, d_z (paired effect size), wins / losses (seeds where a > b / a < b), bootstrap {mean, low, high, p, p_holm, significant, n_frames} or None.
    """
    questions = []
    for key, a, b, text in QUESTIONS:
        recs = [r for d in domains if (r := _pair(cells, a, b, d)) is not None]
        questions.append({"key": key, "a": a, "b": b, "text": text, "per_domain": recs})
    tested = [r for q in questions for r in q["per_domain"] if "p" in r]
    holm_family(tested, alpha=alpha)
    for q in questions:
        q["statement"] = _statement(q["text"], q["per_domain"])
    out = {"questions": questions, "family_size": len(tested), "alpha": alpha,
           "rule": "per domain: paired t-test over the seeds both rows completed, paired frame bootstrap on the "
                   "domain's test frames; Holm–Bonferroni over every (question, domain) whose rows differ; "
                   "identical per-seed scores = the same adapter, left out of the family"}
    out["markdown"] = findings_markdown(out)  # what reports print as is (they read JSON, not this module)
    return out


def findings_markdown(findings: dict[str, Any]) -> list[str]:
    """The findings as a statement list and a per-domain table (markdown lines)."""
    lines = [f"Each question per domain ({findings['rule']}; family of {findings['family_size']}):", ""]
    lines += [f"- {q['statement']}" for q in findings["questions"]]
    rows = []
    for q in findings["questions"]:
        for r in q["per_domain"]:
            d, b = r.get("diff"), r.get("bootstrap")
            rows.append("| " + " | ".join([
                f"{r['a']} − {r['b']}", r["domain"], str(len(r["seeds"])),
                f"{r['params_a']:,} / {r['params_b']:,}",
                "same adapter" if r["identical"] else (f"{100 * d['mean']:+.2f}" if d else "–"),
                f"[{100 * d['low']:+.2f}, {100 * d['high']:+.2f}]" if d else "–",
                (f"{r['p_holm']:.3g}" + (" *" if r["significant"] else "")) if "p_holm" in r else "–",
                (f"[{100 * b['low']:+.2f}, {100 * b['high']:+.2f}], Holm p {b['p_holm']:.3g}"
                 if b and "p_holm" in b else "–")]) + " |")
    if rows:
        lines += ["", "| question | domain | seeds | encoder params (a / b) | Δ (x100) | 95% CI (seeds) | Holm p "
                  "| frame bootstrap 95% CI |", "|---|---|---|---|---|---|---|---|", *rows]
    return lines

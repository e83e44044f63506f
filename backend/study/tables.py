"""The experiment tables from the cell JSONs of a suite, as markdown (tables.md) and JSON (tables.json).

Values are mean ± std over seeds (point mIoU per domain; the mean over the table's domains). Every comparison
has two tests side by side: a paired t-test over seeds (of the mean over the table's domains) with its 95 % CI,
and a paired frame bootstrap (per instance, each method averaged over the seeds both have, resampling the test
frames of every domain; every cell of a domain evaluates the same frames). They answer different questions: the
t-test whether a difference survives retraining (seeds), the bootstrap whether it survives other test frames for
these trained models (a seed-level offset can pass the bootstrap alone). Holm–Bonferroni runs over each
family: in each table, the reference vs every other row; and, where the table has the positive control
(`decoder-only`), every encoder adapter vs it (the gain over decoder training), with a plain verdict on whether
LoRA beats it, paired over the seeds. Encoder parameters are exact per domain (RepSAM's plan and the rows
matched to it differ by domain). The study's report adds the learning rates chosen on validation (lr.json) and
which blocks moved (paired CKA base vs adapted, moved/*.json) and its questions tested per domain
(`backend.study.findings`: where the rank plans actually differ, and at which budgets).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from backend.data.imageio import atomic_write_bytes, write_json
from backend.study.cell_scores import cell_bootstrap, cell_score
from backend.study.statistics import holm, mean_ci, paired_ttest

__all__ = ["same_as_notes", "load_cells", "build_tables", "write_tables", "to_markdown", "TABLES", "STUDY_TABLES",
           "STUDY2_TABLES", "CONTROL"]

TABLES = {"main": ("repsam", "Main table: RepSAM (CKA ranks + depth + edge loss) vs baselines (RGB)"),
          "rgb": ("repsam-rgb", "RGB-only isolation: RepSAM without depth vs the same baselines"),
          "ablation": ("repsam", "Ablations (w/o CKA, w/o depth, w/o edge, rank strategies, lambda sweep)")}
STUDY_TABLES = {"main": ("repsam-rgb", "Study: encoder adapters on the shipped weights (RGB, dice + BCE), with the "
                                       "positive control decoder-only"),
                "ablation": ("repsam", "Ablations of RepSAM (depth fusion, edge loss, lambda sweep)")}
STUDY2_TABLES = {"main": ("RepSAM (paper rule)", "Study round two: the paper's rank rule and the calibrated rule against "
                                                 "uniform LoRA at their budgets, their orderings, the control (RGB, "
                                                 "dice + BCE)"),
                 "ablation": ("paper rule + depth, lambda=0.5", "Edge-loss sweep: the paper rule with depth fusion")}
CONTROL = "decoder-only"
NO_ENCODER = ("zero-shot", "decoder-only")  # rows that do not adapt the encoder
METRICS = (("point", "miou"), ("box", "miou"), ("point", "bf1_2px"), ("point", "bf1_diag"))


def load_cells(out: Path, *, base: str | None = None) -> list[dict[str, Any]]:
    """Every cell JSON of a suite folder (only those made on base weights `base`, when given)."""
    cells = [json.loads(p.read_text()) for p in sorted((Path(out) / "cells").glob("*.json"))]
    return [c for c in cells if base is None or c.get("base") == base]


def _fmt(m: float, sd: float, n: int) -> str:
    return f"{100 * m:.1f}" + (f" ± {100 * sd:.1f}" if n > 1 else "")


def _family(pairs: list[tuple[str, str]], per_seed: dict[str, dict[int, float]], by_label: dict[str, list[dict]],
            doms: tuple[str, ...], *, alpha: float = 0.05) -> list[dict] | None:
    """Paired t-tests (seeds both rows completed) and frame bootstraps of a - b for each (a, b), Holm over the
    family for each test."""
    tests = []
    for a, b in pairs:
        common = sorted(set(per_seed.get(a, {})) & set(per_seed.get(b, {})))
        if len(common) < 2:
            continue
        t = paired_ttest([per_seed[a][s] for s in common], [per_seed[b][s] for s in common], name=f"{a} vs {b}")
        rec = t.to_dict()
        rec.update({"a": a, "b": b, "seeds": common, "bootstrap": cell_bootstrap(by_label[a], by_label[b], doms)})
        tests.append(rec)
    if not tests:
        return None
    reject, p_adj = holm([t["p"] for t in tests], alpha=alpha)
    for t, r, pa in zip(tests, reject, p_adj):
        t["p_holm"], t["significant"] = float(pa), bool(r)
    boots = [t for t in tests if t["bootstrap"] is not None]
    if boots:
        reject, p_adj = holm([t["bootstrap"]["p"] for t in boots], alpha=alpha)
        for t, r, pa in zip(boots, reject, p_adj):
            t["bootstrap"]["p_holm"], t["bootstrap"]["significant"] = float(pa), bool(r)
    return tests


def _control_verdict(tests: list[dict] | None, rows: dict[str, dict], lora: str | None) -> str:
    """One plain sentence: does LoRA beat decoder-only, paired over the seeds (the rows share each seed's offsets,
    so the gain is read against the spread of the paired differences, not against either row's own seed spread)?"""
    t = next((t for t in tests or [] if t["a"] == lora), None)
    if lora is None or t is None:
        return "No verdict yet: LoRA vs decoder-only needs at least 2 seeds of both on every domain."
    d = t["diff"]
    gain, n = d["mean"], len(t["seeds"])
    dz = "" if not d.get("std") else f", paired d_z {gain / d['std']:+.1f}"
    paired = f"paired over {n} seeds: 95% CI [{100 * d['low']:+.2f}, {100 * d['high']:+.2f}]{dz}, Holm p {t['p_holm']:.4f}"
    if t["significant"] and gain > 0:
        return (f"{lora} beats decoder-only by {100 * gain:+.2f} mIoU points ({paired}): encoder adapters are told "
                "apart from decoder training at this budget.")
    return (f"**{lora} does NOT beat decoder-only** (gain {100 * gain:+.2f} mIoU points; {paired}). At this budget the "
            "encoder adapters cannot be told apart from decoder training: differences between the encoder rows below "
            "are not evidence about encoder adaptation.")


def build_tables(cells: list[dict], *, variants: list, domains: dict[str, tuple[str, ...]],
                 spec: dict[str, tuple[str, str]] | None = None, lrs: dict[str, Any] | None = None) -> dict[str, Any]:
    """Tables as JSON. `domains[table]` lists the domains a table averages over; `spec` {table: (reference row,
    title)} (default TABLES); `lrs` the lr stage's choice {method: {"lr", ...}} shown per row."""
    out: dict[str, Any] = {}
    for table, (reference, title) in (spec or TABLES).items():
        rows_v = [v for v in variants if table in v.tables]
        doms = tuple(domains.get(table, ()))
        rows: list[dict] = []
        per_seed: dict[str, dict[int, float]] = {}
        by_label: dict[str, list[dict]] = {}
        for v in rows_v:
            cs = [c for c in cells if c["variant"] == v.label and c["domain"] in doms]
            if not cs:
                continue
            by_label[v.label] = cs
            row: dict[str, Any] = {"label": v.label, "method": v.method, "depth": v.depth,
                                   "edge_weight": v.edge_weight, "per_domain": {}, "trainable_encoder": {},
                                   "trainable_total": {}}
            for d in doms:
                dc = [c for c in cs if c["domain"] == d]
                vals = [cell_score(c, d, "point", "miou") for c in dc]
                if vals:
                    row["per_domain"][d] = {"mean": float(np.mean(vals)), "n": len(vals),
                                            "std": float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0}
                    row["trainable_encoder"][d] = int(dc[0]["trainable"]["encoder"])
                    row["trainable_total"][d] = int(dc[0]["trainable"]["total"])
            seeds = sorted({c["seed"] for c in cs})
            complete = [s for s in seeds if all(any(c["seed"] == s and c["domain"] == d for c in cs) for d in doms)]
            for prompt, metric in METRICS:
                by_seed = [float(np.mean([cell_score(c, c["domain"], prompt, metric) for c in cs if c["seed"] == s]))
                           for s in complete]
                if by_seed:
                    ci = mean_ci(by_seed)
                    row[f"{prompt}_{metric}"] = {"mean": ci.mean, "std": ci.std, "n": ci.n}
                if (prompt, metric) == ("point", "miou"):
                    per_seed[v.label] = dict(zip(complete, by_seed))
            if lrs and v.method in lrs:
                row["lr"] = float(lrs[v.method]["lr"])
            row["seconds_per_cell"] = float(np.mean([c["seconds"] for c in cs]))
            twins = {c["domain"]: c["same_as"] for c in cs if c.get("same_as")}
            if twins:  # cells copied from another row that trained the same adapter there
                row["same_as"] = twins
            rows.append(row)
        labels = [r["label"] for r in rows]
        sig = _family([(reference, b) for b in labels if b != reference], per_seed, by_label, doms) \
            if reference in per_seed else None
        control = None
        if CONTROL in per_seed:
            enc = [r["label"] for r in rows if r["method"] not in NO_ENCODER]
            tests = _family([(a, CONTROL) for a in enc], per_seed, by_label, doms)
            lora = next((r["label"] for r in rows if r["method"] == "lora" and not r["depth"]), None)
            control = {"tests": tests, "verdict": _control_verdict(tests, {r["label"]: r for r in rows}, lora)}
        out[table] = {"title": title, "reference": reference, "domains": list(doms), "rows": rows,
                      "significance": sig, "control": control, "metric": "point mIoU (x100), mean ± std over seeds",
                      "same_as_notes": same_as_notes(rows)}
    return out


def _params(d: dict[str, int], doms: list[str]) -> str:
    vals = [d[x] for x in doms if x in d]
    if not vals:
        return "-"
    return f"{vals[0]:,}" if len(set(vals)) == 1 else " / ".join(f"{v:,}" for v in vals)


def _tests_md(tests: list[dict], gain: str) -> list[str]:
    lines = [f"| comparison | {gain} (x100) | 95% CI (seeds) | t | p | p (Holm) | significant | frame bootstrap 95% CI "
             "| p boot (Holm) |", "|---|---|---|---|---|---|---|---|---|"]
    for s in tests:
        d, b = s["diff"], s.get("bootstrap")
        boot = (f"[{100 * b['low']:+.2f}, {100 * b['high']:+.2f}] ({b['n_frames']} frames) | {b['p_holm']:.4f}"
                if b else "n/a | n/a")
        lines.append(f"| {s['name']} | {100 * d['mean']:+.2f} | [{100 * d['low']:+.2f}, {100 * d['high']:+.2f}] | "
                     f"{s['t']:.2f} | {s['p']:.4f} | {s['p_holm']:.4f} | {'yes' if s['significant'] else 'no'} | "
                     f"{boot} |")
    return lines + [""]


def same_as_notes(rows: list[dict]) -> list[str]:
    """One line per row whose cells on some domains were copied from another row that trains the same adapter there
    (a rank plan that is uniform on a domain makes its inverted and shuffled controls the same plan)."""
    out = []
    for r in rows:
        by_twin: dict[str, list[str]] = {}
        for d, twin in sorted((r.get("same_as") or {}).items()):
            by_twin.setdefault(twin, []).append(d)
        for twin, doms in by_twin.items():
            out.append(f"- {r['label']} on {', '.join(doms)}: the same adapter as {twin} there (same config and "
                       "seed), so its cells are that row's, not trained again.")
    return out


def to_markdown(tables: dict[str, Any]) -> str:
    """The tables as markdown."""
    lines: list[str] = []
    for name, t in tables.items():
        if name.startswith("_"):
            continue
        lines += [f"## {t['title']}", "", f"Metric: {t['metric']}; domains: {', '.join(t['domains']) or '-'}", ""]
        if not t["rows"]:
            lines += ["(no cells yet)", ""]
            continue
        ctrl = t.get("control")
        if ctrl:
            lines += [f"Positive control: {ctrl['verdict']}", ""]
        head = ["method", *t["domains"], "mean", "box mIoU", "BF1@2px", "BF1@0.75%diag",
                "enc. params (" + " / ".join(t["domains"]) + ")", "trainable", "lr"]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in t["rows"]:
            pd = r["per_domain"]
            cells = [r["label"]] + [(_fmt(pd[d]["mean"], pd[d]["std"], pd[d]["n"]) if d in pd else "-")
                                    for d in t["domains"]]
            for k in ("point_miou", "box_miou", "point_bf1_2px", "point_bf1_diag"):
                cells.append(_fmt(r[k]["mean"], r[k]["std"], r[k]["n"]) if k in r else "-")
            cells += [_params(r["trainable_encoder"], t["domains"]), _params(r["trainable_total"], t["domains"]),
                      f"{r['lr']:g}" if "lr" in r else "-"]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
        notes = t.get("same_as_notes") or []
        lines += notes + ([""] if notes else [])
        if ctrl is not None:
            lines += [f"### Gain over decoder-only ({name}): each encoder adapter - decoder-only, Holm–Bonferroni "
                      "over this family", ""]
            lines += _tests_md(ctrl["tests"], "gain") if ctrl["tests"] else \
                ["n/a (needs at least 2 seeds with every domain done)", ""]
        lines += [f"### Significance ({name}): {t['reference']} vs each row, paired t-test over seeds and paired "
                  "frame bootstrap, Holm–Bonferroni over this family", ""]
        if not t["significance"]:
            lines += ["n/a (needs at least 2 seeds with every domain done)", ""]
            continue
        lines += _tests_md(t["significance"], "Δ mIoU")
    if tables.get("_findings"):
        from backend.study.findings import findings_markdown

        lines += ["## What the study shows, per domain", "", *findings_markdown(tables["_findings"]), ""]
    moved = tables.get("_moved") or {}
    if moved:
        keys = sorted(moved)
        blocks = sorted({int(b) for k in keys for b in moved[k]["cka"]})
        lines += ["## Which blocks moved: 1 - paired CKA, frozen base vs adapted (0 = unchanged)", "",
                  "Seed " + ", ".join(sorted({str(moved[k]['seed']) for k in keys})) + f"; {moved[keys[0]]['split']} "
                  "frames of each domain; higher = the block's representation changed more.", "",
                  "| block | " + " | ".join(f"{moved[k]['row']} / {moved[k]['domain']}" for k in keys) + " |",
                  "|" + "---|" * (len(keys) + 1)]
        for b in blocks:
            vals = [moved[k]["cka"].get(str(b), moved[k]["cka"].get(b, float("nan"))) for k in keys]
            lines.append(f"| {b} | " + " | ".join(f"{1 - v:.3g}" for v in vals) + " |")
        lines.append("")
    return "\n".join(lines)


def write_tables(out: Path, *, suite, variants: list, base: str | None = None) -> dict[str, Any]:
    """Build the tables of a suite folder (cells of base weights `base`, when given) and write tables.json +
    tables.md (atomically)."""
    out = Path(out)
    design = getattr(suite, "design", "classic")
    spec = {"study": STUDY_TABLES, "study2": STUDY2_TABLES}.get(design, TABLES)
    doms = {"main": tuple(suite.domains), "rgb": tuple(suite.domains),
            "ablation": tuple(suite.ablation_domains) or tuple(suite.domains)}
    lr_path = out / "lr.json"
    lr_rec = json.loads(lr_path.read_text()) if lr_path.exists() else None
    if lr_rec is not None and base is not None and lr_rec.get("base") != base:
        lr_rec = None
    cells = load_cells(out, base=base)
    tables = build_tables(cells, variants=variants, domains=doms, spec=spec,
                          lrs=(lr_rec or {}).get("methods"))
    moved = {p.stem: json.loads(p.read_text()) for p in sorted((out / "moved").glob("*.json"))}
    moved = {k: {kk: v[kk] for kk in ("row", "domain", "seed", "split", "cka")} for k, v in moved.items()
             if base is None or v.get("base") == base}
    if moved:
        tables["_moved"] = moved
    if design == "study":
        from backend.study.findings import study_findings

        tables["_findings"] = study_findings(cells, tuple(suite.domains))
        if suite.ablation_domains:  # round one's lambda sweep read as a trend: post hoc (round two pre-registers it)
            from backend.study.rank_findings import edge_trend

            trend = edge_trend(cells, suite.ablation_domains[0], rows={
                0.0: "+ depth", 0.25: "repsam lambda=0.25", 0.5: "repsam", 1.0: "repsam lambda=1"})
            if trend:
                tables["_trend_post_hoc"] = trend
    if design == "study2":
        from backend.study.rank_findings import study2_report

        tables["_study2"] = study2_report(cells, suite, out)
    write_json(out / "tables.json", tables)
    head = f"Base weights: `{base}` (cells of other weights are left out)\n\n" if base else ""
    head += (f"Steps per cell: {suite.steps} ({getattr(suite, 'steps_source', 'fixed by the suite')}); seeds "
             f"{', '.join(map(str, suite.seeds))}.\n\n")
    if lr_rec:
        head += (f"Learning rates chosen on the validation split ({', '.join(lr_rec['domains'])}, "
                 f"seed{'s' if len(lr_rec.get('seeds') or [0]) > 1 else ''} "
                 f"{', '.join(map(str, lr_rec.get('seeds') or [lr_rec['seed']]))}; {lr_rec['rule']}): " + ", ".join(
                     f"{m} {c['lr']:g}" for m, c in lr_rec["methods"].items()) + ".\n\n")
    if design == "study2":
        from backend.study.rank_findings import study2_markdown

        head += "\n".join(study2_markdown(tables["_study2"])) + "\n\n"
    atomic_write_bytes(out / "tables.md", (head + to_markdown(tables)).encode())
    return tables

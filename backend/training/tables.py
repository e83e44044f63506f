"""The experiment tables from the cell JSONs of a suite: main, RGB-only isolation, ablations and significance,
as markdown (tables.md) and JSON (tables.json). Values are mean ± std over seeds; significance is a paired
t-test over seeds (of the mean over the table's domains) with 95 % CIs and Holm–Bonferroni per table.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from backend.data.imageio import atomic_write_bytes, write_json
from backend.training.statistics import compare_to_reference, mean_ci

__all__ = ["load_cells", "build_tables", "write_tables", "TABLES"]

TABLES = {"main": ("repsam", "Main table: RepSAM (CKA ranks + depth + edge loss) vs baselines (RGB)"),
          "rgb": ("repsam-rgb", "RGB-only isolation: RepSAM without depth vs the same baselines"),
          "ablation": ("repsam", "Ablations (w/o CKA, w/o depth, w/o edge, rank strategies, lambda sweep)")}
METRICS = (("point", "miou"), ("box", "miou"), ("point", "bf1_2px"), ("point", "bf1_diag"))


def load_cells(out: Path, *, base: str | None = None) -> list[dict[str, Any]]:
    """Every cell JSON of a suite folder (only those made on base weights `base`, when given)."""
    cells = [json.loads(p.read_text()) for p in sorted((Path(out) / "cells").glob("*.json"))]
    return [c for c in cells if base is None or c.get("base") == base]


def _score(cell: dict, domain: str, prompt: str, metric: str) -> float:
    ds = cell["eval"]["datasets"]
    d = ds.get(domain) or next(iter(ds.values()))
    return float(d[prompt][metric])


def _fmt(m: float, sd: float, n: int) -> str:
    return f"{100 * m:.1f}" + (f" ± {100 * sd:.1f}" if n > 1 else "")


def build_tables(cells: list[dict], *, variants: list, domains: dict[str, tuple[str, ...]]) -> dict[str, Any]:
    """Tables as JSON. `domains[table]` lists the domains a table averages over."""
    out: dict[str, Any] = {}
    for table, (reference, title) in TABLES.items():
        rows_v = [v for v in variants if table in v.tables]
        doms = domains[table]
        rows = []
        per_seed: dict[str, dict[int, float]] = {}
        for v in rows_v:
            cs = [c for c in cells if c["variant"] == v.label and c["domain"] in doms]
            if not cs:
                continue
            row: dict[str, Any] = {"label": v.label, "method": v.method, "depth": v.depth,
                                   "edge_weight": v.edge_weight, "per_domain": {}}
            for d in doms:
                vals = [_score(c, d, "point", "miou") for c in cs if c["domain"] == d]
                if vals:
                    row["per_domain"][d] = {"mean": float(np.mean(vals)), "std": float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0, "n": len(vals)}
            seeds = sorted({c["seed"] for c in cs})
            complete = [s for s in seeds if all(any(c["seed"] == s and c["domain"] == d for c in cs) for d in doms)]
            for prompt, metric in METRICS:
                by_seed = [float(np.mean([_score(c, c["domain"], prompt, metric) for c in cs if c["seed"] == s]))
                           for s in complete]
                if by_seed:
                    ci = mean_ci(by_seed)
                    row[f"{prompt}_{metric}"] = {"mean": ci.mean, "std": ci.std, "n": ci.n}
                if (prompt, metric) == ("point", "miou"):
                    per_seed[v.label] = dict(zip(complete, by_seed))
            row["trainable_encoder"] = int(cs[0]["trainable"]["encoder"])
            row["trainable_total"] = int(cs[0]["trainable"]["total"])
            row["seconds_per_cell"] = float(np.mean([c["seconds"] for c in cs]))
            rows.append(row)
        sig = None
        if reference in per_seed:
            common = sorted(set.intersection(*(set(d) for d in per_seed.values()))) if per_seed else []
            if len(common) >= 2 and len(per_seed) >= 2:
                scores = {k: [v[s] for s in common] for k, v in per_seed.items()}
                sig = [t.to_dict() for t in compare_to_reference(scores, reference)]
        out[table] = {"title": title, "reference": reference, "domains": list(doms), "rows": rows,
                      "significance": sig, "metric": "point mIoU (x100), mean ± std over seeds"}
    return out


def to_markdown(tables: dict[str, Any]) -> str:
    """The tables as markdown."""
    lines: list[str] = []
    for name, t in tables.items():
        lines += [f"## {t['title']}", "", f"Metric: {t['metric']}; domains: {', '.join(t['domains']) or '-'}", ""]
        if not t["rows"]:
            lines += ["(no cells yet)", ""]
            continue
        head = ["method", *t["domains"], "mean", "box mIoU", "BF1@2px", "BF1@0.75%diag", "enc. params", "trainable"]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in t["rows"]:
            cells = [r["label"]] + [(_fmt(r["per_domain"][d]["mean"], r["per_domain"][d]["std"], r["per_domain"][d]["n"])
                                     if d in r["per_domain"] else "-") for d in t["domains"]]
            for k in ("point_miou", "box_miou", "point_bf1_2px", "point_bf1_diag"):
                cells.append(_fmt(r[k]["mean"], r[k]["std"], r[k]["n"]) if k in r else "-")
            cells += [f"{r['trainable_encoder']:,}", f"{r['trainable_total']:,}"]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
        lines += [f"### Significance ({name}): {t['reference']} vs each row, paired t-test over seeds, "
                  "Holm–Bonferroni", ""]
        if not t["significance"]:
            lines += ["n/a (needs at least 2 seeds with every domain done)", ""]
            continue
        lines += ["| comparison | Δ mIoU (x100) | 95% CI | t | p | p (Holm) | significant |", "|---|---|---|---|---|---|---|"]
        for s in t["significance"]:
            d = s["diff"]
            lines.append(f"| {s['name']} | {100 * d['mean']:+.2f} | [{100 * d['low']:+.2f}, {100 * d['high']:+.2f}] | "
                         f"{s['t']:.2f} | {s['p']:.4f} | {s['p_holm']:.4f} | {'yes' if s['significant'] else 'no'} |")
        lines.append("")
    return "\n".join(lines)


def write_tables(out: Path, *, suite, variants: list, base: str | None = None) -> dict[str, Any]:
    """Build the tables of a suite folder (cells of base weights `base`, when given) and write tables.json +
    tables.md (atomically)."""
    doms = {"main": tuple(suite.domains), "rgb": tuple(suite.domains),
            "ablation": tuple(suite.ablation_domains) or tuple(suite.domains)}
    tables = build_tables(load_cells(out, base=base), variants=variants, domains=doms)
    write_json(Path(out) / "tables.json", tables)
    head = f"Base weights: `{base}` (cells of other weights are left out)\n\n" if base else ""
    atomic_write_bytes(Path(out) / "tables.md", (head + to_markdown(tables)).encode())
    return tables

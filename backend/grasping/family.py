"""One Holm family over every comparison the grasping table reports, across all its scenarios.

Per-scenario reports (`backend.grasping.report`) correct only within a scenario. The table claims something for
every (model vs zero-shot, scenario) cell at once, so its correction must span them all: this module collects
the seed-level t-tests and the per-trial McNemar tests of every scenario report and applies Holm to each kind
as one family (the t-tests over seeds; the McNemar tests, including the direct RepSAM vs LoRA ones). The outcomes
that depend on the mask's outline get their own family of paired tests (`backend.grasping.outline`), kept under
"outline".
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from backend.atomic import atomic_write_text
from backend.grasping.outline import outline_tests

__all__ = ["holm_family", "write_family", "family_markdown", "outline_effect"]


def holm_family(reports: dict[str, dict[str, Any]], *, alpha: float = 0.05) -> dict[str, Any]:
    """Holm-adjust every comparison of every scenario report as one family per test kind.

    Args:
        reports: scenario -> the dict of its `grasping.json` (`GraspReport.to_dict()`).
        alpha: family-wise error rate.

    Returns:
        {"alpha", "ttest": [...], "mcnemar": [...], "scenarios": [...], "outline": {...}}: each entry names
        scenario, model, the model it is compared with, the raw p, the Holm-adjusted p and whether it survives;
        McNemar entries keep the discordant counts; "outline" is `outline_tests(reports)` (its own family).
    """
    from statsmodels.stats.multitest import multipletests

    ttests: list[dict[str, Any]] = []
    mcn: list[dict[str, Any]] = []
    for scenario in sorted(reports):
        for row in reports[scenario].get("aggregates", []):
            t = row.get("test")
            if t and t.get("p") is not None:
                ttests.append({"scenario": scenario, "model": row["model"], "vs": t["vs"], "diff": t["diff"],
                               "n_seeds": t.get("n_seeds"), "p": t["p"]})
            tests = ([row["mcnemar"]] if row.get("mcnemar") else []) + list((row.get("vs") or {}).values())
            for m in tests:
                mcn.append({"scenario": scenario, "model": row["model"], **m})
    for family in (ttests, mcn):
        if family:
            reject, p_adj, _, _ = multipletests([f["p"] for f in family], alpha=alpha, method="holm")
            for f, pa, rej in zip(family, p_adj, reject):
                f.update(p_holm=float(pa), significant=bool(rej))
    return {"alpha": alpha, "scenarios": sorted(reports), "ttest": ttests, "mcnemar": mcn,
            "outline": outline_tests(reports, alpha=alpha),
            "note": f"Holm over all {len(ttests)} seed-level t-tests and, separately, all {len(mcn)} McNemar tests "
                    f"of the {len(reports)} scenarios"}


def family_markdown(family: dict[str, Any]) -> str:
    """The family as a markdown table: one line per comparison, survivors marked."""
    lines = [f"Holm family ({family['note']}, alpha {family['alpha']}):", "",
             "| scenario | model | vs | test | effect | p | p (Holm, family) |", "|---|---|---|---|---|---|---|"]
    for f in family["ttest"]:
        lines.append(f"| {f['scenario']} | {f['model']} | {f['vs']} | t over {f['n_seeds']} seeds | "
                     f"{100 * f['diff']:+.1f} pp | {f['p']:.3g} | {f['p_holm']:.3g}{' *' if f['significant'] else ''} |")
    for f in family["mcnemar"]:
        lines.append(f"| {f['scenario']} | {f['model']} | {f['vs']} | McNemar, {f['n_pairs']} paired trials | "
                     f"{f['only_model']} only {f['model'].split('/')[-1]} / {f['only_other']} only "
                     f"{f['vs'].split('/')[-1]} | {f['p']:.3g} | {f['p_holm']:.3g}{' *' if f['significant'] else ''} |")
    out = family.get("outline") or {}
    if out.get("tests"):
        lines += ["", f"Outline outcomes ({out['note']}, alpha {out['alpha']}; effect = model − vs, mean over the "
                  "paired trials):", "", "| scenario | model | vs | outcome | test | effect | p | p (Holm, outline) |",
                  "|---|---|---|---|---|---|---|---|"]
        for f in out["tests"]:
            lines.append(f"| {f['scenario']} | {f['model']} | {f['vs']} | {f['outcome']} | {f['test']}, "
                         f"{f['n_pairs']} paired trials | {outline_effect(f)} | {f['p']:.3g} | "
                         f"{f['p_holm']:.3g}{' *' if f['significant'] else ''} |")
    return "\n".join(lines) + "\n"


def outline_effect(test: dict[str, Any]) -> str:
    """One outline test's effect as text: "-1.6 cm" / "+15.6 pp", or "6 / 15 trials" (only model / only vs)."""
    if test["test"] == "mcnemar":
        return f"{test['only_model']} / {test['only_other']} {test['unit']}"
    return f"{test['mean_diff']:+.1f} {test['unit']}"


def write_family(root: str | Path) -> Path | None:
    """Read every `<root>/<scenario>/grasping.json`, compute the family, write it into each of them (key
    "family") and to `<root>/family.json` + `family.md`. Returns the family.json path (None: no report yet)."""
    root = Path(root)
    paths = {p.parent.name: p for p in sorted(root.glob("*/grasping.json"))}
    if not paths:
        return None
    reports = {sc: json.loads(p.read_text()) for sc, p in paths.items()}
    family = holm_family(reports)
    for sc, p in paths.items():
        reports[sc]["family"] = family
        atomic_write_text(p, json.dumps(reports[sc], indent=1, allow_nan=False))
    out = root / "family.json"
    atomic_write_text(out, json.dumps(family, indent=1, allow_nan=False))
    atomic_write_text(root / "family.md", family_markdown(family))
    return out

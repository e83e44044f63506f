"""The "Failure signals" section of docs/results.md and README's sentence on it, from
bench/results/signals/summary.json (called by scripts/readme_tables.py; reads files only, no torch)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parents[1]
PATH = ROOT / "bench" / "results" / "signals" / "summary.json"
COMBINED = "combined"
ORDER = ("predicted_iou", "stability", "jitter", "depth_boundary", "depth_spread", "disagreement", "combined")
LABEL = {"predicted_iou": "SAM's predicted IoU", "stability": "stability score", "jitter": "prompt jitter",
         "depth_boundary": "boundary on depth edges", "depth_spread": "depth MAD (lower = right)",
         "disagreement": "model disagreement (lower = right)", "combined": "combination (leave-one-domain-out)"}


def _load(path: Path) -> dict[str, Any] | None:
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return d if isinstance(d, dict) and d.get("domains") else None


def _f(v: Any, d: int = 2) -> str:
    return "-" if v is None or v != v else f"{v:.{d}f}"


def verdict(d: dict[str, Any]) -> str:
    """One sentence: does the combination ship, on how many domains it beat predicted IoU, and the best signal."""
    best: dict[str, list[float]] = {}
    for e in d["domains"].values():
        for s, v in e["signals"].items():
            if v["rho"] is not None and v["rho"] == v["rho"]:
                best.setdefault(s, []).append(v["rho"])
    mean = {s: sum(v) / len(v) for s, v in best.items() if v}
    top = max(mean, key=mean.get) if mean else None
    ships = ("so it ships as the Failures tab's default ranking of unlabelled data" if d["ship_combination"] else
             "so it does NOT ship: the Failures tab ranks unlabelled data by SAM's predicted IoU")
    rho_wins = sum(1 for e in d["domains"].values() if COMBINED in e["signals"] and "predicted_iou" in e["signals"]
                   and (e["signals"][COMBINED]["rho"] or -2) > (e["signals"]["predicted_iou"]["rho"] or -2))
    name = "the combination's" if top == COMBINED else f"that of {LABEL.get(top, top)}"
    return (f"The combination beats SAM's predicted IoU alone on {d['wins']} of {d['n_domains']} domains ({ships}); "
            + (f"the highest mean Spearman ρ over the domains is {name} (ρ = {mean[top]:.2f}; predicted IoU "
               f"{mean.get('predicted_iou', float('nan')):.2f}), and the combination's ρ is higher on {rho_wins} of "
               f"{d['n_domains']} domains, but the rule also asks that its precision at the worst 10 % be no lower."
               if top else ""))


def section(stamp: Callable[[set[str]], list[str]], path: Path = PATH) -> list[str]:
    """Markdown lines: heading, protocol, the weights stamp, the per-domain table, the decision, the command."""
    out = ["## Failure signals", ""]
    d = _load(path)
    if d is None:
        return out + ["No failure-signal validation yet: `python -m bench.bench_signals`."]
    counts = d.get("counts", {})
    n_txt = ", ".join(f"{k} {v['objects']} objects on {v['frames']} frames" for k, v in counts.items() if v["rows"])
    out += [f"`python -m bench.bench_signals`: label-free signals of each predicted mask against its true IoU, on the "
            f"study's test splits ({', '.join(d['study_domains'])}) and the demo domains "
            f"({', '.join(d['demo_domains'])}; {d.get('demo_seed')}-seeded renders no shipped adapter trained on), "
            f"for sam-tiny zero-shot and the shipped adapters ({', '.join(d['models'])}). Prompt: one point per "
            f"object, {d['prompt']}; masks upscaled {d.get('upscale', 'bilinearly')}. Instances capped per domain "
            f"({n_txt}); each row pools every model's mask of those objects. ρ: Spearman with the true IoU of the "
            "signal oriented higher = more likely right; P@10 %: precision of the signal's least confident 10 % "
            f"at finding the 10 % of lowest IoU (chance ≈ 0.10); 95 % CIs: {d['n_boot']} bootstrap resamples over "
            "instances. The combination (a logistic regression of the five single-model signals) is scored "
            "leave-one-domain-out: its score on a domain comes from a fit on the other domains only.", ""]
    partial = [k for k, ok in (d.get("complete") or {}).items() if not ok]
    if partial:
        out += [f"**PARTIAL: {', '.join(partial)} stopped before the cap of {d.get('max_instances')} objects / "
                f"{d.get('max_frames')} frames (a shared, loaded CPU); the rows hold the frames done so far and the "
                "CIs say how little that is.**", ""]
    out += stamp({d["base_identity"]} if d.get("base_identity") else set()) + [""]
    out += ["| domain | masks | signal | ρ | ρ 95 % CI | P@10 % | P@10 % CI |", "|---|---|---|---|---|---|---|"]
    for dom, e in d["domains"].items():
        for s in ORDER:
            v = e["signals"].get(s)
            if v is None:
                continue
            out.append(f"| {dom} | {e['n']} | {LABEL[s]} | {_f(v['rho'])} | {_f(v['rho_ci'][0])}..{_f(v['rho_ci'][1])} "
                       f"| {_f(v['p_at_k'])} | {_f(v['p_at_k_ci'][0])}..{_f(v['p_at_k_ci'][1])} |")
    beats = [dom for dom, e in d["domains"].items() if e.get("combined_beats_baseline")]
    out += ["", f"Rule (fixed before the run): {d['rule']}. Beaten on: {', '.join(beats) or 'no domain'}. "
                + verdict(d)]
    m = d.get("machine", {})
    out += ["", f"`{d['command']}` on {d.get('cpu') or m.get('cpu', 'an unrecorded CPU')} ({m.get('cpus', '?')} CPUs, "
                f"load average {m.get('load_avg', ['?'])[0]}: a shared machine)."]
    return out


def headline(path: Path = PATH) -> list[str]:
    """README's sentence on the failure signals, or nothing before the bench has run."""
    d = _load(path)
    if d is None:
        return []
    return ["Label-free failure signals (for data without ground truth), validated against the true IoU per domain: "
            + verdict(d) + " Table: [docs/results.md](docs/results.md#failure-signals); how the studio uses them: "
            "[docs/failures.md](docs/failures.md)."]

"""Write docs/results.md and README's results and grasping blocks from the JSON the benchmarks wrote (nothing by hand).

    python scripts/readme_tables.py            # rewrite docs/results.md and README's block between the markers
    python scripts/readme_tables.py --check    # exit 1 (and say which) when either differs from what it would write

Reads, and only reads (no torch, no model: a test runs --check):
- backend/models/weights/sam-tiny.json (the shipped weights' card) and sam-tiny.safetensors (their identity);
- bench/results/bench_sam_tiny.json and its `--refine none` twin (zero-shot quality at 640x480);
- backend/models/weights/adapters/SUMMARY.json (the shipped adapters on each domain's test split);
- bench/results/cka/*.json and cka/plans/*.json (layer-wise domain CKA reports and their rank plans);
- bench/results/experiments/<suite>/suite.json + tables.json (the experiment suite);
- bench/results/grasping/<scenario>/grasping.json (the grasping evaluation);
- bench/results/bench_{data,synthetic,predictor,cka,jobs,train,studio,grasping}.json (engine speed).

Every table is stamped with the base weights it ran on. The shipped identity is the one
`backend.training.model.base_identity("sam-tiny", "embedded")` gives ("sam-tiny@sha256:<first 16 hex digits of
the file's sha256>"), computed here the same way without importing the engine. A table whose JSON records other
weights gets "STALE: made on <id>, shipped weights are <id>" right above it. A JSON that records no identity
says "weights not recorded"; it is marked stale only where the JSON proves a difference (a pretraining step, the
card's held-out metrics or an input size that differ from the shipped card's).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import sys
import tempfile
from pathlib import Path
from typing import Any, Iterable

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"
WEIGHTS = ROOT / "backend" / "models" / "weights"
DOC = ROOT / "docs" / "results.md"
README = ROOT / "README.md"
BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"
GRASP_BEGIN, GRASP_END = "<!-- grasping:begin -->", "<!-- grasping:end -->"
DOMAINS = ("tabletop", "transparent", "clutter", "bin", "sequence", "textureless")
SCENARIOS = ("standard", "transparent", "clutter", "bin")
ID_RE = re.compile(r"(?:random:)?[A-Za-z0-9_.-]+@sha256:[0-9a-f]{16}")
GRASP_LABELS = {"oracle": "oracle (GT mask)", "box-only": "box-only", "sam-tiny": "sam-tiny zero-shot",
                "backend/models/weights/adapters/lora": "+ LoRA (shipped)",
                "backend/models/weights/adapters/repsam": "+ RepSAM (shipped)",
                "backend/models/weights/adapters/repsam-rgb": "+ RepSAM-RGB (shipped)"}
ADAPTER_ROWS = (("zero-shot", "sam-tiny zero-shot"), ("lora", "+ LoRA r 8 (RGB, no edge loss)"),
                ("repsam", "+ RepSAM (CKA ranks, depth fusion, edge loss)"),
                ("repsam-rgb", "+ RepSAM-RGB (CKA ranks, edge loss, no depth)"))
OLD_CKA = "(report format 1: regenerate with scripts/refresh_shipped.sh)"


# ---------------------------------------------------------------------------------------------------- identity
def file_sha16(path: Path) -> str:
    """First 16 hex digits of a file's sha256, as `backend.training.model.file_sha16`."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


class Shipped:
    """The shipped sam-tiny: identity, pretraining step, input size and held-out metrics (from its card)."""

    def __init__(self, root: Path = ROOT) -> None:
        weights = root / "backend" / "models" / "weights"
        self.identity = f"sam-tiny@sha256:{file_sha16(weights / 'sam-tiny.safetensors')}"
        self.card = load(weights / "sam-tiny.json") or {}
        self.step = self.card.get("step")
        self.metrics = self.card.get("metrics")
        resized = self.card.get("input_resized") or []
        curve = self.card.get("curve") or [{}]
        self.input_px = resized[-1]["to_px"] if resized else curve[-1].get("input_px")

    def describe(self) -> str:
        px = f", {self.input_px} px input" if self.input_px else ""
        return f"`{self.identity}` (pretraining step {self.step}{px})"


def stamp(shipped: Shipped, ids: Iterable[str] | None, *, unrecorded: str = "", differs: str = "") -> list[str]:
    """The lines right above a table: which weights it ran on, and STALE when they are not the shipped ones.

    ids: the base identities the table's JSON records (None or empty: not recorded); unrecorded: what the JSON
    does record about its weights when it has no identity; differs: non-empty when that record proves the
    weights differ from the shipped ones (it names what they were)."""
    ids = sorted(set(ids or ()))
    if ids:
        lines = ["Weights: " + ", ".join(f"`{i}`" for i in ids) + "."]
        other = [i for i in ids if i != shipped.identity]
        if other:
            lines.insert(0, f"**STALE: made on {', '.join(f'`{i}`' for i in other)}, shipped weights are "
                            f"`{shipped.identity}`.**")
        return lines
    lines = ["Weights: weights not recorded" + (f" ({unrecorded})" if unrecorded else "") + "."]
    if differs:
        lines.insert(0, f"**STALE: made on {differs}, shipped weights are {shipped.describe()}.**")
    return lines


def base_ids(value: Any) -> set[str]:
    """Every base-weights identity in a string (e.g. 'dir:sha256:...+sam-tiny@sha256:...'), random ones included."""
    if not isinstance(value, str):
        return set()
    out = set(ID_RE.findall(value))
    if value.startswith("random:"):
        out.add(value.split("+")[0])
    return out


def recorded_ids(d: dict) -> set[str]:
    """Identities a JSON records in one of the fields that hold them (top level or its config)."""
    out: set[str] = set()
    for src in (d, d.get("config") if isinstance(d.get("config"), dict) else {}):
        for key in ("base", "base_identity", "weights_identity", "model_id"):
            out |= base_ids(src.get(key))
    return out


# ---------------------------------------------------------------------------------------------------- helpers
def load(path: Path) -> Any:
    return json.loads(path.read_text()) if path.exists() else None


def rel(path: Path) -> str:
    return path.relative_to(ROOT).as_posix() if path.is_relative_to(ROOT) else path.as_posix()


def _name(path: Path) -> str:
    """A path relative to the repository when it is inside it (tests pass folders elsewhere)."""
    try:
        return rel(path)
    except ValueError:
        return path.name


def f3(v: float | None) -> str:
    return "" if v is None else f"{v:.3f}"


def pm(mean: float, std: float, scale: float = 100.0, d: int = 1) -> str:
    return f"{scale * mean:.{d}f} ± {scale * std:.{d}f}"


def table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + \
        ["| " + " | ".join(r) + " |" for r in rows]


def mean(xs: list[float]) -> float:
    return sum(xs) / len(xs)


# ---------------------------------------------------------------------------------------------------- sections
def quality(shipped: Shipped) -> list[str]:
    """sam-tiny zero-shot at 640x480 (bench/bench_sam_tiny.py), refined masks and the bilinear twin."""
    p = RESULTS / "bench_sam_tiny.json"
    bench = load(p)
    if not bench:
        return ["## sam-tiny zero-shot quality", "", f"No `{rel(p)}` yet: run `python bench/bench_sam_tiny.py`."]
    twin_p = RESULTS / f"bench_sam_tiny__shipped__seed{bench['natural_seed']}__bilinear.json"
    twin = load(twin_p)
    plain = {r["dataset"]: r for r in twin["rows"]} if twin else {}
    out = ["## sam-tiny zero-shot quality", "",
           f"`{bench['command']}` at {bench.get('resolution', '640x480')}: every instance of the frames below, "
           "farthest-interior-point and tight-box prompts; masks "
           + ("upscaled through the colour-guided filter (" + ", ".join(f"{k} {v}" for k, v in
                                                                        bench["mask_refine"].items()) + ")"
              if bench.get("mask_refine") else "upscaled bilinearly")
           + (f"; the last column is the same logits upscaled bilinearly (`{twin['command']}`, `{rel(twin_p)}`)"
              if twin else "") + f". JSON: `{rel(p)}`.", ""]
    out += _sam_tiny_stamp(shipped, bench, twin) + [""]
    ci = bench.get("natural_ci95_frame_bootstrap") or {}
    rows = []
    for r in bench["rows"]:
        q = plain.get(r["dataset"])
        pt, bx = f3(r["point mIoU"]), f3(r["box mIoU"])
        if r["dataset"].startswith("natural (held-out)") and ci:
            pt += f" [{ci['point']['low']:.3f}, {ci['point']['high']:.3f}]"
            bx += f" [{ci['box']['low']:.3f}, {ci['box']['high']:.3f}]"
        rows.append([r["dataset"], str(r.get("frames", "")), str(r["instances"]), pt, bx, f3(r["point BF1@2px"])]
                    + ([f"{q['point mIoU']:.3f} / {q['box mIoU']:.3f} / {q['point BF1@2px']:.3f}" if q else ""]
                       if twin else []))
    out += table(["dataset", "frames", "instances", "point mIoU", "box mIoU", "point BF1@2px"]
                 + (["bilinear: point / box / BF1"] if twin else []), rows)
    if ci:
        out += ["", f"Brackets: 95 % intervals from a bootstrap over the {bench['natural_frames']} natural frames "
                    "(whole frames resampled). Quality targets on natural: "
                + ", ".join(f"`{k}` {'met' if v else 'NOT met'}" for k, v in bench["targets_met"].items()) + "."]
    val_p = RESULTS / "bench_sam_tiny__shipped__seed515151.json"
    val = load(val_p)
    if val and val.get("natural_ci95_frame_bootstrap"):
        c = val["natural_ci95_frame_bootstrap"]
        out += ["", f"Validation seed {val['natural_seed']} (`{val['command']}`, `{rel(val_p)}`), "
                    f"{val['natural_frames']} natural frames: point {c['point']['mean']:.3f} [{c['point']['low']:.3f}, "
                    f"{c['point']['high']:.3f}], box {c['box']['mean']:.3f} [{c['box']['low']:.3f}, "
                    f"{c['box']['high']:.3f}]. "
                + " ".join(_sam_tiny_stamp(shipped, val, None))]
    by_size = bench.get("natural_by_size")
    if by_size:
        out += ["", "Natural (held-out) instances by their area at the model's input:", ""]
        out += table(["area at input (px)", "instances", "share", "point mIoU", "box mIoU"],
                     [[str(r["area at input (px)"]), str(r["instances"]), f"{r['share']:.2f}", f3(r["point mIoU"]),
                       f3(r["box mIoU"])] for r in by_size])
    return out


def _sam_tiny_stamp(shipped: Shipped, *benches: dict | None) -> list[str]:
    """bench_sam_tiny records the weights' pretraining step and card metrics, not their sha256."""
    ids: set[str] = set()
    seen, differs = [], ""
    for b in benches:
        if not b:
            continue
        ids |= recorded_ids(b)
        step = b.get("weights_step")
        seen.append(f"`{b.get('weights')}` weights, pretraining step {step}")
        if b.get("weights") not in (None, "shipped", "embedded") and step is None:
            differs = differs or f"`{b.get('weights')}` (a file other than the shipped one)"
        elif step is not None and step != shipped.step:
            differs = differs or f"sam-tiny pretraining step {step} (sha256 not recorded)"
        elif b.get("weights_card_metrics") is not None and b.get("weights_card_metrics") != shipped.metrics:
            differs = differs or f"sam-tiny step {step} with other held-out card metrics (sha256 not recorded)"
    if ids:
        return stamp(shipped, ids)
    seen = list(dict.fromkeys(seen))
    same = "" if differs else "; step and held-out card metrics equal the shipped card's"
    return stamp(shipped, None, unrecorded="; ".join(seen) + same, differs=differs)


def adapters(shipped: Shipped, *, headline: bool = False) -> list[str]:
    """The shipped LoRA / RepSAM adapters vs zero-shot on each domain's test split (SUMMARY.json); `headline`: only
    the weights stamp (README links the table)."""
    p = WEIGHTS / "adapters" / "SUMMARY.json"
    s = load(p)
    if not s:
        return [f"No `{rel(p)}` yet: run `python scripts/train_shipped_adapters.py`."]
    rows = []
    for key, label in ADAPTER_ROWS:
        if "test" not in (s.get(key) or {}):  # an adapter not shipped (yet)
            continue
        t = s[key]["test"]
        pts = [t[d]["point"]["miou"] for d in DOMAINS]
        box = [t[d]["box"]["miou"] for d in DOMAINS]
        rows.append([label] + [f3(v) for v in pts] + [f3(mean(pts)), f3(mean(box))])
    ids = recorded_ids(s)
    lines = stamp(shipped, ids, unrecorded=f"pretraining step {s.get('weights_step')}")
    if headline:
        return lines
    tab = table(["model (point mIoU)", *DOMAINS, "mean", "box mean"], rows)
    tr = {k: (s.get(k) or {}).get("trainable", {}) for k in ("lora", "repsam", "repsam-rgb")}
    plan = s.get("plan") or {}
    return ["## Shipped adapters", "",
            f"`python scripts/train_shipped_adapters.py` ({s['lora'].get('steps')} steps each on the training splits "
            "of all six domains), scored on each domain's test split with the farthest-interior-point prompt "
            f"(point mIoU; box mIoU mean in the last column). JSON: `{rel(p)}`.", ""] + lines + [""] + tab + \
        ["", f"Trainable: LoRA encoder {tr['lora'].get('encoder', 0):,} + decoder {tr['lora'].get('decoder', 0):,}; "
             f"RepSAM encoder {tr['repsam'].get('encoder', 0):,} + decoder {tr['repsam'].get('decoder', 0):,} + depth "
             f"head {tr['repsam'].get('depth', 0):,}"
             + (f"; RepSAM-RGB encoder {tr['repsam-rgb'].get('encoder', 0):,} + decoder "
                f"{tr['repsam-rgb'].get('decoder', 0):,}" if tr["repsam-rgb"] else "") + ". RepSAM's ranks per block: "
             + " ".join(str(plan[k]) for k in sorted(plan, key=int)) + "."]


def cka(shipped: Shipped, folder: Path = RESULTS / "cka") -> list[str]:
    """Layer-wise domain CKA reports (version 2: value, floor and the shift test per block; version 1: a note)."""
    reports = [(p, load(p)) for p in sorted(folder.glob("*.json"))]
    reports = [(p, d) for p, d in reports if isinstance(d, dict) and "layers" in d]
    out = ["## Layer-wise domain CKA", "",
           "`python -m backend.analysis` (reports in `bench/results/cka/`, rerun by `scripts/refresh_shipped.sh`). "
           "Per block: ρ (mean ± std over seeds) / the same-domain floor; `*` = shifted beyond the floor (one-sided "
           "paired t-test over seeds of floor − ρ, Holm across blocks).", ""]
    if (ROOT / "docs" / "images" / "cka_sam_tiny.png").exists():
        out += ["![domain CKA per block](images/cka_sam_tiny.png)", ""]
    old = [(p, d) for p, d in reports if int(d.get("version", 1)) < 2]
    new = [(p, d) for p, d in reports if int(d.get("version", 1)) >= 2]
    groups: dict[tuple, list[tuple[Path, dict]]] = {}
    for p, d in new:
        groups.setdefault((d["model"], d["source"], d["measure"], len(d["layers"])), []).append((p, d))
    for (model, source, measure, n_layers), reps in groups.items():
        out += [f"### {model}: {measure} CKA, source `{source}`", ""]
        ids = set().union(*(recorded_ids(d) for _, d in reps))
        out += stamp(shipped, ids, unrecorded=f"reports name the model `{model}`") + [""]
        names = [_target(p, d) for p, d in reps]
        rows = []
        for i in range(n_layers):
            row = [str(i)]
            for _, d in reps:
                ls = d["layers"][i]
                cell = f"{f3(ls['value'])} ± {f3(ls['std'])}"
                if ls.get("floor") is not None:
                    cell += f" / {f3(ls['floor'])}" + (" *" if ls.get("shifted") else "")
                row.append(cell)
            rows.append(row)
        out += table(["block", *names], rows) + [""]
        for name, (p, d) in zip(names, reps):
            shifted = [ls["layer"] for ls in d["layers"] if ls.get("shifted")]
            has_floor = d.get("floor_test") is not None and all(ls.get("floor") is not None for ls in d["layers"])
            verdict = (f"block{'s' if len(shifted) > 1 else ''} {', '.join(map(str, shifted))} shifted beyond the "
                       "floor" if shifted
                       else "no measurable shift above the floor") if has_floor else "no floor in this report"
            cfg = d.get("config") or {}
            n_s, n_t = cfg.get("n_images_source"), cfg.get("n_images_target")
            extra = [f"tokens {d.get('tokens', 'valid')}",
                     f"{n_s} source + {n_t} target images per seed" if n_s and n_t else
                     f"{d.get('n_images')} images per seed (source + target)",
                     f"seeds {', '.join(map(str, d.get('seeds', [])))}"]
            out.append(f"- **{name}**: {verdict} ({'; '.join(extra)}; `{_name(p)}`)")
            out += [f"  - warning: {w}" for w in d.get("warnings") or []]
        tests = sorted({d["floor_test"] for _, d in reps if d.get("floor_test")})
        out += [""] + [f"Floor test: {t}" for t in tests] + ([""] if tests else [])
    if old:
        out += ["Reports in the old format (no floor, no shift test): their numbers are not shown.", ""]
        out += [f"- `{_name(p)}` ({_target(p, d)}): {OLD_CKA}" for p, d in old] + [""]
    for p in sorted((folder / "plans").glob("*.json")):
        plan = load(p)
        ranks = plan.get("ranks") or {}
        out.append(f"Rank plan `{_name(p)}` ({plan.get('strategy')}): ranks per block "
                   + " ".join(str(ranks[k]) for k in sorted(ranks, key=int))
                   + f"; {plan.get('trainable_params', 0):,} LoRA parameters (budget {plan.get('budget', 0):,})"
                   + (f"; {plan['method']}" if plan.get("method") else "") + ". "
                   + " ".join(stamp(shipped, recorded_ids(plan), unrecorded="a plan of the reports above")))
    return out


def _target(p: Path, d: dict) -> str:
    t = str(d.get("target", ""))
    return Path(t).name if t and t != "list" else p.stem


def experiments(shipped: Shipped) -> list[str]:
    """The experiment suite's main, RGB-only and ablation tables (tables.json) stamped with suite.json's base."""
    out = ["## Experiment suite"] + pilots(shipped)
    for folder in sorted((RESULTS / "experiments").glob("*/")):
        suite, tabs = load(folder / "suite.json"), load(folder / "tables.json")
        cfg = (suite or {}).get("suite") or {}
        if not suite or not (tabs or cfg.get("design") in ("study", "study2")):  # a study shows its state early
            continue
        tabs = tabs or {}
        out += ["", f"### Suite `{cfg.get('name', folder.name)}`", "",
                f"`python -m backend.study --suite {cfg.get('name', folder.name)}`: "
                f"{cfg.get('steps')} training steps per cell ({cfg.get('batch_images')} images × "
                f"{cfg.get('prompts_per_image')} prompts), seeds {', '.join(map(str, cfg.get('seeds', [])))}, "
                + (f"a {cfg['image_size']} px input, " if cfg.get("image_size") else "")
                + "scored on each domain's test split ("
                + (f"≤ {cfg['max_eval_frames']} frames" if cfg.get("max_eval_frames") else "every frame")
                + "). Full tables (box mIoU, "
                f"boundary F1): `{rel(folder / 'tables.md')}`.", ""]
        out += stamp(shipped, recorded_ids(suite)) + [""]
        if cfg.get("design") == "study":
            out += _study_state(folder, suite, tabs)
            out += study_summary(shipped, folder) + [""]
        if cfg.get("design") == "study2":
            out += study2_section(folder, suite, tabs)
            continue
        for key in ("main", "rgb", "ablation"):
            t = tabs.get(key)
            if t:
                out += _suite_table(t) + [""]
                if (t.get("control") or {}).get("tests"):
                    out += _control_tests(t) + [""]
        if tabs.get("_findings"):
            out += ["#### What the study shows, per domain", "", *tabs["_findings"]["markdown"], ""]
        if tabs.get("_trend_post_hoc"):
            out += _trend_lines(tabs["_trend_post_hoc"], "Post hoc, not pre-registered (round two pre-registers it)")
        if tabs.get("_moved"):
            out += _moved_table(tabs["_moved"]) + [""]
        if cfg.get("design") == "study":
            out += adapter_motion(shipped) + [""]
    return out


def adapter_motion(shipped: Shipped, path: Path = RESULTS / "bench_adapter_motion.json") -> list[str]:
    """How far each PEFT row moved the encoder's weights in the study's budget (bench/bench_adapter_motion.py),
    and the row that moved it least against the positive control; [] before the benchmark has run."""
    d = load(path)
    if not d or not d.get("rows"):
        return []
    rows, rel = d["rows"], "sum |dW| / LoRA's"  # the benchmark's column names
    least = min(rows, key=lambda r: r[rel])
    gap = least["point mIoU (study)"] - d["decoder_only_point_miou"]
    return ["#### How far each adapter moves the encoder", "",
            f"`python bench/bench_adapter_motion.py`: each row's {d['domain']} cell (seed {d['seed']}) retrained "
            f"exactly as the study trained it ({d['steps']} steps), then the weight change ΔW of every adapted "
            "`attn.qkv` / `attn.proj` read by probing the layer with the identity; ||ΔW||_F / ||W||_F per layer "
            f"(mean, max), the encoder's total ||ΔW||_F against LoRA r 8's, and the cell's point mIoU from the study "
            f"(decoder-only: {d['decoder_only_point_miou']:.4f}). Measured on {d['machine'].get('cpu', '?')}.", "",
            *stamp(shipped, base_ids(d.get("base"))), "",
            *table(["row", "encoder params", "lr", "mean ‖ΔW‖/‖W‖", "max ‖ΔW‖/‖W‖", "total ‖ΔW‖ / LoRA r 8's",
                    "point mIoU"],
                   [[r["row"], f"{r['encoder params']:,}", f"{r['lr']:g}", f"{r['mean |dW|/|W|']:.2e}",
                     f"{r['max |dW|/|W|']:.2e}", f"{r[rel]:.2f}", f"{r['point mIoU (study)']:.4f}"]
                    for r in rows]), "",
            f"{least['row']} moved the encoder least: {least[rel]:.2f}× as far as LoRA r 8, and its "
            f"point mIoU is {gap:+.4f} from decoder-only's."
            + (" PEFT's AdaLoRA starts its singular values E at zero and its A, B at std 0.02, so ΔW = B·diag(E)·A "
               "grows from a product of three small factors (LoRA starts B at zero and A at Kaiming scale, so its first "
               "steps move ΔW directly)." if least["method"] == "adalora" else "")]


def _study_state(folder: Path, suite: dict, tabs: dict) -> list[str]:
    """How far a study is, where its steps came from and the learning rates chosen on validation."""
    cfg, base = suite.get("suite") or {}, suite.get("base")
    done = 0
    for c in (folder / "cells").glob("*.json"):
        try:
            done += json.loads(c.read_text()).get("base") == base
        except (OSError, json.JSONDecodeError):
            continue
    total = suite.get("n_cells")
    out = [f"**Progress: {done}{f' of {total}' if total else ''} cells done** (cells land as they finish; the tables "
           "below hold what has landed). Steps: " + str(cfg.get("steps_source", "fixed by the suite")) + "."]
    lr = load(folder / "lr.json")
    if lr and lr.get("base") == base:
        out += ["", f"Learning rates chosen on the validation split ({', '.join(lr.get('domains', []))}, seed "
                    f"{lr.get('seed')}; {lr.get('rule')}): " + ", ".join(
                        f"{m} {c['lr']:g} (grid " + ", ".join(f"{k}: {v:.3f}" for k, v in c.get("grid", {}).items())
                        + ")" for m, c in (lr.get("methods") or {}).items()) + "."]
    elif lr is None:
        out += ["", "Learning-rate stage: not finished yet."]
    return out + [""]


def study2_section(folder: Path, suite: dict, tabs: dict) -> list[str]:
    """Study round two: its pre-registered plan, how far its stages are (CKA, lr stage, cells) and, from its
    tables.json, the per-domain questions with their verdicts (interim until every cell has landed)."""
    cfg, base = suite.get("suite") or {}, suite.get("base")
    out = [f"Pre-registered: [{rel(folder / 'PLAN.md')}](../{rel(folder / 'PLAN.md')}) (committed before its first "
           "cell; later changes are appended there with a date and a reason)."]
    cka = [d for d in cfg.get("domains", []) if (load(folder / "cka" / f"{d}.json") or {}).get("base") == base]
    indep = [d for d in cka if ((load(folder / "cka" / f"{d}.json") or {}).get("report") or {}).get("config", {})
             .get("independent_seeds")]
    out += ["", f"CKA for the plans: {len(cka)} of {len(cfg.get('domains', []))} domains measured"
            + (f" (independent seeds: {', '.join(indep) or 'none'})" if cka else "") + "."]
    trials = [t for t in (load(p) for p in sorted((folder / "lr").glob("*.json"))) if t and t.get("base") == base]
    lr = load(folder / "lr.json")
    if lr and lr.get("base") == base:
        out += ["", f"Learning rates chosen on the validation splits ({', '.join(lr.get('domains', []))}; seeds "
                    f"{', '.join(map(str, lr.get('seeds') or [lr.get('seed')]))}; {lr.get('rule')}): " + "; ".join(
                        f"{m} {c['lr']:g} (curve " + ", ".join(f"{k}: {v:.3f}" for k, v in c.get("grid", {}).items())
                        + (", edge still wins" if c.get("edge_wins") else "") + ")"
                        for m, c in (lr.get("methods") or {}).items()) + "."]
    else:
        out += ["", f"Learning-rate stage: {len(trials)} trial(s) done, not finished yet."]
    rep = tabs.get("_study2")
    if rep:
        out += ["", *rep["markdown"]]
    else:
        out += ["", f"**Interim: 0 of {suite.get('n_cells', '?')} cells have landed.**"]
    return out + [""]


def _trend_lines(tr: dict, label: str) -> list[str]:
    """The edge-loss trend test (a linear contrast over lambda across seeds) in one paragraph."""
    t = tr["trend"]
    return [f"{label}: the linear trend of point mIoU over the edge-loss weight on {tr['domain']} ({tr['rule']}; "
            f"{len(tr['seeds'])} seeds): " + ", ".join(f"λ {lam:g}: {100 * m:.1f}" for lam, m in
                                                        zip(tr["lambdas"], tr["means"]))
            + f"; slope {100 * t['slope']['mean']:+.2f} points per unit λ, 95% CI [{100 * t['slope']['low']:+.2f}, "
              f"{100 * t['slope']['high']:+.2f}], p {t['p']:.3g}, negative in "
              f"{sum(x < 0 for x in t['slopes'])} of {len(t['slopes'])} seeds.", ""]


def _control_tests(t: dict) -> list[str]:
    """The positive-control family: each encoder adapter minus decoder-only, Holm over that family."""
    rows = []
    for s in t["control"]["tests"]:
        d, b = s["diff"], s.get("bootstrap")
        rows.append([s["name"], f"{100 * d['mean']:+.2f}", f"[{100 * d['low']:+.2f}, {100 * d['high']:+.2f}]",
                     f"{s['p_holm']:.2g}" + (" *" if s.get("significant") else ""),
                     f"[{100 * b['low']:+.2f}, {100 * b['high']:+.2f}]" if b else "–"])
    return [f"Gain over decoder-only ({t['title']}): each encoder adapter − decoder-only in point mIoU × 100, paired "
            "over seeds, Holm over this family; beside it the paired frame bootstrap CI:", ""] + \
        table(["comparison", "gain", "95% CI (seeds)", "Holm p", "95% CI (frames)"], rows)


def _moved_table(moved: dict) -> list[str]:
    """Which blocks moved: 1 − paired CKA between the frozen base and each kept adapter, per block."""
    keys = sorted(moved)
    blocks = sorted({int(b) for k in keys for b in moved[k]["cka"]})
    rows = [[str(b), *[f"{1 - moved[k]['cka'].get(str(b), float('nan')):.3g}" for k in keys]] for b in blocks]
    return ["Which blocks moved: 1 − paired CKA, frozen base vs adapted (seed "
            + ", ".join(sorted({str(moved[k]["seed"]) for k in keys})) + " adapters; 0 = unchanged):", ""] + \
        table(["block", *[f"{moved[k]['row']} / {moved[k]['domain']}" for k in keys]], rows)


def pilots(shipped: Shipped) -> list[str]:
    """Every pilot of the study (<study>/pilot*/pilot.json): the first pilot, then the later ones by folder name."""
    study = RESULTS / "experiments" / "study"
    paths = sorted(study.glob("pilot*/pilot.json"), key=lambda q: (q.parent.name != "pilot", q.parent.name))
    if not paths:
        return []
    out = ["", "### The study's pilot", "",
           "`python -m backend.study.pilot`: learning curves of the positive control (decoder-only) and LoRA r 8, "
           "validation point mIoU after k steps. The study's budget is the smallest step at which LoRA beats the "
           "control in every seed by more than the seed spread on every pilot domain."]
    for path in paths:
        out += pilot(shipped, path=path, heading=f"#### `{path.parent.name}`")
    return out


def pilot(shipped: Shipped, *, path: Path | None = None, heading: str = "### The study's pilot") -> list[str]:
    """One pilot (backend.study.pilot): its settings, curves, the rule's gain vs spread per step and what it chose
    so far, stamped with the pilot's base weights."""
    path = path or RESULTS / "experiments" / "study" / "pilot" / "pilot.json"
    d = load(path)
    if not d:
        return []
    cfg, choice = d.get("config") or {}, d.get("choice") or {}
    steps = [int(s) for s in cfg.get("steps", [])]
    px = f"a {cfg['image_size']} px input" if cfg.get("image_size") else "the architecture's own input size"
    methods = cfg.get("methods", [])
    rates = (f"lr {cfg.get('lr')} for every run" if cfg.get("adapter_lr") in (None, cfg.get("lr")) else
             f"{methods[-1] if methods else 'the adapter'}'s encoder at lr {cfg.get('adapter_lr')}, every mask decoder "
             f"(the control's included) at lr {cfg.get('lr')}")
    out = ["", heading, "",
           f"{' and '.join(methods)} on {', '.join(cfg.get('domains', []))}, seeds "
           f"{', '.join(map(str, cfg.get('seeds', [])))}; {rates}, constant after warmup; {cfg.get('batch_images')} "
           f"image(s) × {cfg.get('prompts_per_image')} prompts per step, {px}; ≤ {cfg.get('max_val_frames')} validation "
           f"frames. Curves: `{rel(path.parent / 'pilot.md')}`.", ""]
    out += stamp(shipped, base_ids(d.get("base"))) + [""]
    rows = []
    for dom, by_m in (d.get("curves") or {}).items():
        for m, by_s in by_m.items():
            for seed, c in sorted(by_s.items()):
                rows.append([dom, m, str(seed), *[f"{c[str(k)]:.3f}" if str(k) in c else "–" for k in steps]])
    out += table(["domain", "method", "seed", *[f"step {k}" for k in steps]], rows)
    per_step = choice.get("per_step") or {}
    lines = []
    for step in steps:
        row = per_step.get(str(step)) or {}
        cells = "; ".join(f"{dom}: LoRA − control {v['gain_min']:+.3f} (worst seed) vs spread {v['spread']:.3f}"
                          + (" **clear**" if v.get("clear") else "") for dom, v in row.items() if v)
        if cells:
            lines.append(f"- step {step}: {cells}")
    if lines:
        out += [""] + lines
    done = sum(len(by_s) for by_m in (d.get("curves") or {}).values() for by_s in by_m.values())
    want = len(cfg.get("domains", [])) * len(cfg.get("methods", [])) * len(cfg.get("seeds", []))
    stopped = path.parent / "SUPERSEDED.md"  # a pilot stopped on purpose says why (one line, written by hand)
    verdict = (f"**Stopped after {done} of {want} curves, superseded**: {stopped.read_text().strip()}"
               if stopped.exists() and done < want else
               f"**No budget chosen yet** ({done} of {want} curves done)" if done < want else
               f"**Chosen budget: {choice['step']} steps.**" if choice.get("step") else
               "**No step of the grid separates LoRA from decoder-only beyond the seed spread**: at these budgets "
               "the encoder adapters cannot be told apart from decoder training.")
    return out + ["", verdict]


def _suite_table(t: dict) -> list[str]:
    ref = t.get("reference")
    sig = {s["name"].split(" vs ", 1)[1]: s for s in t.get("significance") or [] if " vs " in s["name"]}
    doms = t["domains"]

    def enc(r: dict, key: str = "trainable_encoder") -> str:  # one count (older tables.json), or exact per domain
        v = r.get(key) or {}
        if isinstance(v, int):
            return f"{v:,}"
        vals = [v[d] for d in doms if d in v]
        return "-" if not vals else f"{vals[0]:,}" if len(set(vals)) == 1 else " / ".join(f"{x:,}" for x in vals)

    rows = []
    for r in t["rows"]:
        s = sig.get(r["label"])
        # the tests are "<reference> vs <row>": show the row minus the reference
        delta = "–" if r["label"] == ref or not s else (
            f"{-100 * s['diff']['mean']:+.2f} (p {s['p_holm']:.2g}{' *' if s.get('significant') else ''})")
        def cell(x: dict | None) -> str:  # a domain or a mean not landed yet (a running study) shows "–"
            return pm(x["mean"], x["std"]) if x else "–"

        cells = [cell(r["per_domain"].get(d)) for d in doms] if len(doms) > 1 else []
        rows.append([r["label"], *cells, cell(r.get("point_miou")), cell(r.get("point_bf1_2px")), delta, enc(r),
                     enc(r, "trainable_total")])
    head = ["method", *(doms if len(doms) > 1 else [])]
    head += ["mean" if len(doms) > 1 else f"{doms[0]}", "BF1@2px", f"Δ vs {ref} (Holm p)", "encoder params",
             "trained params (all parts: encoder, decoder, depth branch)"]
    sig_rows = [name for name, x in sig.items() if x.get("significant")]
    control = [f"Positive control: {t['control']['verdict']}", ""] if t.get("control") else []
    return control + [f"{t['title']}. {t.get('metric', '')}; Δ = row − {ref}, paired t-test over seeds, Holm across the "
            "comparisons, * = significant at 0.05:", ""] + table(head, rows) + \
        ["", f"Different from {ref} after Holm correction: " + (", ".join(sig_rows) if sig_rows else "none") + "."] + \
        _same_as(t)


def _moved_sentence(moved: dict) -> str | None:
    """One sentence on which blocks moved: the largest 1 − paired CKA and whether the deepest third of the blocks
    moved more than the shallowest third in every kept adapter (None without a moved analysis)."""
    if not moved:
        return None
    best = max(((1 - v, int(b), m) for m in moved.values() for b, v in m["cka"].items()), key=lambda x: x[0])
    deeper = []
    for m in moved.values():
        blocks = sorted(int(b) for b in m["cka"])
        k = max(1, len(blocks) // 3)
        lo = sum(1 - m["cka"][str(b)] for b in blocks[:k]) / k
        hi = sum(1 - m["cka"][str(b)] for b in blocks[-k:]) / k
        deeper.append(hi > lo)
    return (f"Which blocks moved (1 − paired CKA, frozen base vs adapted, seed {best[2]['seed']} adapters): at most "
            f"{best[0]:.3g} (block {best[1]}, {best[2]['row']} on {best[2]['domain']}); the deepest third of the blocks "
            + ("moved more than the shallowest third in every one of the " if all(deeper) else
               f"moved more than the shallowest third in {sum(deeper)} of the ") + f"{len(deeper)} adapters.")


def _family_sentence(t: dict) -> str | None:
    """One sentence on a table's reference-vs-every-row family: which rows differ after Holm, by how much (None
    while the family has no test yet)."""
    tests = [x for x in t.get("significance") or [] if " vs " in x.get("name", "")]
    if not tests:
        return None
    ref, doms = t["reference"], ", ".join(t["domains"])
    sig = [x for x in tests if x.get("significant")]
    where = f"({'mean over ' if len(t['domains']) > 1 else 'on '}{doms}, Holm over its {len(tests)} comparisons)"
    if not sig:
        return f"{t['title']} {where}: no row differs from {ref}."
    return f"{t['title']} {where}: " + "; ".join(
        f"{x['name'].split(' vs ', 1)[1]} − {ref} {-100 * x['diff']['mean']:+.2f} points (Holm p {x['p_holm']:.2g})"
        for x in sig) + f" differ from {ref}; the other {len(tests) - len(sig)} rows do not."


def _same_as(t: dict) -> list[str]:
    """Rows whose cells on a domain are another row's (the same adapter trained there): tables.json's notes."""
    notes = t.get("same_as_notes") or []
    return ["", *notes] if notes else []


def _family_entries(reps: dict[str, dict]) -> tuple[dict, dict, dict | None]:
    """The one-family Holm results of the grasping reports (backend.grasping.family), keyed (scenario, model) for
    the seed-level t-tests and (scenario, model, vs) for the McNemar tests; empty when the reports predate it."""
    fam = next((r["family"] for r in reps.values() if r.get("family")), None)
    if fam is None:
        return {}, {}, None
    tt = {(f["scenario"], f["model"]): f for f in fam.get("ttest", [])}
    mc = {(f["scenario"], f["model"], f["vs"]): f for f in fam.get("mcnemar", [])}
    return tt, mc, fam


def _grasp_parts(shipped: Shipped, folder: Path) -> dict[str, list[str]] | None:
    """The grasping report's pieces (intro, stamp, success table, what survives Holm, RepSAM vs LoRA, outline
    outcomes) from <folder>/<scenario>/grasping.json; None when no scenario has a report."""
    reps = {sc: load(folder / sc / "grasping.json") for sc in SCENARIOS}
    reps = {sc: r for sc, r in reps.items() if r}
    if not reps:
        return None
    first = next(iter(reps.values()))
    ids = set()
    for r in reps.values():
        for rec in r.get("records", []):
            ids |= base_ids(rec.get("model_id"))
    tt, mc, fam = _family_entries(reps)
    test_text = ("its paired-t p over seeds and the exact McNemar p over the paired trials (same scene, same prompt), "
                 f"both Holm-corrected as one family over every comparison of the table ({fam['note']})"
                 if fam else "its Holm-corrected paired-t p over seeds (Holm within each scenario: these reports "
                 "predate the one-family correction and the McNemar test)")
    parts: dict[str, list[str]] = {"outline": []}
    parts["intro"] = [
           f"`python -m backend.grasping --scenario all` ({len(first['seeds'])} seeds × {first['trials']} trials per "
           "scenario, Panda arm). Success rate in %, mean ± std over seeds (mask IoU on the first view); for the "
           f"other models, the difference from `{first.get('baseline')}` in percentage points and {test_text} "
           "(* = significant at 0.05). Scenes without a graspable target are left out of "
           "every row: " + ", ".join(f"{sc} {r['aggregates'][0].get('n_no_target', 0)}" for sc, r in reps.items())
           + ". Complete: " + ("yes" if all(r.get("complete") for r in reps.values()) else "no")
           + ". Full tables (collision, slip, regrasps, time per grasp): `bench/results/grasping/grasping.md`."]
    parts["stamp"] = stamp(shipped, ids)
    parts["current"] = [] if fam is None or any(x.startswith("**STALE") for x in parts["stamp"]) else ["yes"]
    rows = []
    for m in first["models"]:
        cells = []
        for sc, r in reps.items():
            a = next((x for x in r["aggregates"] if x["model"] == m), None)
            if a is None:
                cells.append("")
                continue
            cell = f"{pm(a['mean']['success'], a['std']['success'])} ({a['mean']['iou']:.2f})"
            c = mc.get((sc, m, first.get("baseline")))
            t = a.get("test")
            if fam and (sc, m) in tt:
                f = tt[(sc, m)]
                cell += f"; {100 * f['diff']:+.1f}, p {f['p_holm']:.2g}" + (" *" if f["significant"] else "")
                if c:
                    cell += (f"; McNemar {c['only_model']}/{c['only_other']}, p {c['p_holm']:.2g}"
                             + (" *" if c["significant"] else ""))
            elif t and t.get("p_holm") is not None:
                cell += f"; {100 * t['diff']:+.1f}, p {t['p_holm']:.2g}" + (" *" if t.get("significant") else "")
            cells.append(cell)
        rows.append([GRASP_LABELS.get(m, m), *cells])
    parts["table"] = table(["model", *reps], rows)
    parts["reading"] = _grasp_reading(fam, first.get("baseline"), list(reps)) if fam else []
    parts["headline"] = _grasp_headline(fam, first.get("baseline"), list(reps)) if fam else []
    outline = [k for k in ("collision", "grasp_offset_m", "finger_on_target") if k in first["aggregates"][0]["mean"]]
    if len(outline) == 3:
        parts["outline"] = ["Outcomes that depend on the mask's outline (collision with neighbours in %, grasp point's offset "
                "from the target's true centroid in cm, share of finger contacts on the target in %):", ""]
        orows = []
        for m in first["models"]:
            cells = []
            for r in reps.values():
                a = next((x for x in r["aggregates"] if x["model"] == m), None)
                mm = (a or {}).get("mean") or {}
                # a report written before the outline outcomes existed (a scenario not rerun yet) shows "–"
                cells.append("–" if not all(k in mm for k in outline) else
                             # the report's aggregate of grasp_offset_m is already in cm (report.METRICS)
                             f"{100 * mm['collision']:.0f} / {mm['grasp_offset_m']:.1f} / "
                             f"{100 * mm['finger_on_target']:.0f}")
            orows.append([GRASP_LABELS.get(m, m), *cells])
        parts["outline"] += table(["model", *reps], orows)
    parts["outline_tests"] = _outline_tests(fam)
    return parts


OUTLINE_NAMES = {"grasp_offset_m": "grasp offset", "finger_on_target": "finger contacts on target",
                 "collision": "collisions"}


def _grasp_reading(fam: dict, baseline: str | None, scenarios: list[str]) -> list[str]:
    """The plain reading of the grasping family (README and results.md): what survives the one-family Holm on success
    (`_success_reading`), then what survives the outline outcomes' own family (`_outline_reading`). Only survivors
    are called differences; the rest is stated as counts. Listed in the table's scenario order."""
    def order(fs: list[dict]) -> list[dict]:  # the family lists its scenarios alphabetically
        rank = {sc: i for i, sc in enumerate(scenarios)}
        return sorted(fs, key=lambda f: rank.get(f["scenario"], len(rank)))

    tests = order(((fam.get("outline") or {}).get("tests")) or [])
    return _success_reading(fam, order(fam.get("mcnemar", [])), baseline) + (
        _outline_reading(tests, scenarios) if tests else [])


def _grasp_headline(fam: dict, baseline: str | None, scenarios: list[str]) -> list[str]:
    """README's one-paragraph reading of the family: per model, the scenarios where its McNemar test against the
    baseline survives (more or fewer grasps), whether a seed-level t-test survives, each direct comparison, and how
    many outline tests survive. The p values and counts stay in docs/results.md (`_grasp_reading`)."""
    def label(m: str) -> str:
        return GRASP_LABELS.get(m, m)

    rank = {sc: i for i, sc in enumerate(scenarios)}
    mcn = sorted(fam.get("mcnemar", []), key=lambda f: rank.get(f["scenario"], len(rank)))
    said = []
    for m in dict.fromkeys(f["model"] for f in mcn if f["vs"] == baseline):
        fs = [f for f in mcn if f["model"] == m and f["vs"] == baseline]
        parts = [f"{word} targets in {', '.join(f['scenario'] for f in x)} ({len(x)} of {len(fs)})"
                 for word, x in (("more", [f for f in fs if f["significant"] and f["only_model"] > f["only_other"]]),
                                 ("fewer", [f for f in fs if f["significant"] and f["only_model"] < f["only_other"]]))
                 if x]
        said.append(f"{label(m)} grasps " + " and ".join(parts) if parts else f"{label(m)}: no difference survives")
    text = (f"Over one Holm family ({len(mcn)} paired McNemar tests and {len(fam.get('ttest', []))} seed-level "
            f"t-tests), against {label(baseline)}: " + "; ".join(said) + ".")
    tt = fam.get("ttest", [])
    if tt:
        n = sum(f["significant"] for f in tt)
        text += f" {n or 'No'} seed-level t-test{'' if n == 1 else 's'} survive{'s' if n == 1 else ''}."
    direct = [f for f in mcn if f["vs"] != baseline]
    for m, v in dict.fromkeys((f["model"], f["vs"]) for f in direct):
        surv = [f["scenario"] for f in direct if (f["model"], f["vs"]) == (m, v) and f["significant"]]
        text += (f" {label(m)} vs {label(v)}: " + (f"differ in {', '.join(surv)}." if surv else
                                                    "no difference survives."))
    tests = ((fam.get("outline") or {}).get("tests")) or []
    if tests:
        text += (f" Outline outcomes (their own family): {sum(f['significant'] for f in tests)} of {len(tests)} "
                 "paired tests survive.")
    return [text]


def _where(fs: list[dict]) -> str:
    """McNemar results as "standard (28 / 3, p 8.8e-05), bin (...)": trials only the model / only the other grasped."""
    return ", ".join(f"{f['scenario']} ({f['only_model']} / {f['only_other']}, p {f['p_holm']:.2g})" for f in fs)


def _success_reading(fam: dict, mcn: list[dict], baseline: str | None) -> list[str]:
    """Per model, the scenarios where its per-trial McNemar test vs the baseline survives (more or fewer grasps) and
    where not; whether any seed-level t-test survives; each direct comparison (RepSAM vs LoRA)."""
    def label(m: str) -> str:
        return GRASP_LABELS.get(m, m)

    lines = [f"What survives one Holm family over the table's comparisons ({fam['note']}), in plain words:"]
    for m in dict.fromkeys(f["model"] for f in mcn if f["vs"] == baseline):
        fs = [f for f in mcn if f["model"] == m and f["vs"] == baseline]
        won = [f for f in fs if f["significant"] and f["only_model"] > f["only_other"]]
        lost = [f for f in fs if f["significant"] and f["only_model"] < f["only_other"]]
        rest = [f["scenario"] for f in fs if not f["significant"]]
        said = [f"grasps {word} targets than {label(baseline)} on the paired trials in {_where(x)}"
                for word, x in (("more", won), ("fewer", lost)) if x]
        lines.append(f"- {label(m)}: " + ("; ".join(said) if said else f"no difference from {label(baseline)} "
                                                                        "survives")
                     + (f"; not beyond chance in {', '.join(rest)}" if rest and said else "") + ".")
    tt = fam.get("ttest", [])
    if tt:
        surv = [f for f in tt if f["significant"]]
        lines.append("- Seed-level t-tests: " + (
            "; ".join(f"{label(f['model'])} in {f['scenario']} ({100 * f['diff']:+.1f} pp, p {f['p_holm']:.2g})"
                      for f in surv) if surv else
            f"none survives ({max(f['n_seeds'] or 0 for f in tt)} seeds per scenario; smallest Holm p "
            f"{min(f['p_holm'] for f in tt):.2g})") + ".")
    direct = [f for f in mcn if f["vs"] != baseline]
    for m, v in dict.fromkeys((f["model"], f["vs"]) for f in direct):
        fs = [f for f in direct if (f["model"], f["vs"]) == (m, v)]
        surv = [f for f in fs if f["significant"]]
        counts = ", ".join(f"{f['scenario']} {f['only_model']} / {f['only_other']}" for f in fs if not f["significant"])
        lines.append(f"- {label(m)} vs {label(v)} directly: " + (f"differ in {_where(surv)}" if surv else
                     "no difference survives") + (f" (trials only one of the two grasped: {counts})" if counts else "")
                     + ".")
    return lines


def _outline_reading(tests: list[dict], scenarios: list[str]) -> list[str]:
    """Per comparison, the outline outcomes that survive their own Holm family (better or worse), and the scenarios
    where nothing does."""
    lines = ["", f"Outline outcomes, as their own Holm family ({len(tests)} paired tests, Wilcoxon signed-rank and "
             "exact McNemar: grasp offset from the true centroid, finger contacts on the target, collisions):"]
    surv = [f for f in tests if f["significant"]]
    for m, v in dict.fromkeys((f["model"], f["vs"]) for f in surv):
        fs = [f for f in surv if (f["model"], f["vs"]) == (m, v)]
        lines.append(f"- {GRASP_LABELS.get(m, m)} vs {GRASP_LABELS.get(v, v)}: " + "; ".join(
            f"{OUTLINE_NAMES[f['outcome']]} {_outline_effect(f)}{' trials' if f['test'] == 'mcnemar' else ''} "
            f"in {f['scenario']} (p {f['p_holm']:.2g}, {'better' if f.get('better') else 'worse'})" for f in fs) + ".")
    quiet = [s for s in scenarios if not any(f["scenario"] == s for f in surv)]
    if not surv:
        lines.append("- None survives.")
    elif quiet:
        lines.append(f"- Nothing survives in {', '.join(quiet)}.")
    return lines


def _outline_tests(fam: dict | None) -> list[str]:
    """The family's paired tests of the outline outcomes (`backend.grasping.outline`, written into family.json) as a
    table, one row per scenario and comparison (what survives is said by `_grasp_reading`)."""
    out = (fam or {}).get("outline") or {}
    tests = out.get("tests") or []
    if not tests:
        return []
    rows: dict[tuple[str, str, str], dict[str, str]] = {}
    for f in tests:
        rows.setdefault((f["scenario"], f["model"], f["vs"]), {})[f["outcome"]] = (
            f"{_outline_effect(f)}, p {f['p_holm']:.2g}" + (" *" if f["significant"] else ""))
    lines = [f"Paired tests of those outcomes on the trials both models attempted ({out['note']}; Δ = model − the "
             "model it is compared with, mean over the paired trials; collisions as trials only this model / only "
             "the other collided; p Holm-corrected over the whole outline family, * = significant at 0.05):", ""]
    return lines + table(["scenario", "model vs", *OUTLINE_NAMES.values()],
                         [[sc, f"{GRASP_LABELS.get(m, m)} vs {GRASP_LABELS.get(v, v)}",
                           *[r.get(k, "") for k in OUTLINE_NAMES]] for (sc, m, v), r in rows.items()])


def _outline_effect(f: dict) -> str:
    """One outline test's effect: "6 / 15" (trials only this model / only the other collided) or "-1.6 cm"."""
    return f"{f['only_model']} / {f['only_other']}" if f["test"] == "mcnemar" else f"{f['mean_diff']:+.1f} {f['unit']}"


def _join(*blocks: list[str]) -> list[str]:
    """Non-empty blocks of lines, one blank line between them."""
    out: list[str] = []
    for b in blocks:
        if b:
            out += ([""] if out else []) + b
    return out


def grasping(shipped: Shipped, *, folder: Path | None = None) -> list[str]:
    """docs/results.md's grasping section: every piece of the report."""
    p = _grasp_parts(shipped, folder or RESULTS / "grasping")
    if p is None:
        return ["## Grasping", "", "No grasping results yet (`python -m backend.grasping`)."]
    return ["## Grasping", ""] + _join(p["intro"], p["stamp"], p["table"], p["reading"], p["outline"],
                                       p["outline_tests"])


def grasping_block(shipped: Shipped, *, folder: Path | None = None) -> str:
    """README's grasping block: the stamp and a one-paragraph headline of what survives the one-family correction
    (the success table and the full reading stay in docs/results.md)."""
    p = _grasp_parts(shipped, folder or RESULTS / "grasping")
    lines = [GRASP_BEGIN]
    if p is None:
        lines += ["No grasping results yet: run the command above."]
    elif not p["current"]:  # made on other weights, or before the one-family correction: not a headline
        lines += _join(p["stamp"][:1], ["The committed grasping reports predate the shipped weights or the one-family "
                                    "Holm correction, so no result is claimed here until the command above has "
                                    "rerun them; their tables stay, marked, in "
                                    "[docs/results.md](docs/results.md#grasping)."])
    else:
        lines += _join(p["stamp"], p["headline"], ["The p values, success rates per scenario and model, the seed-level "
                                                   "tests and every outcome: "
                                                   "[docs/results.md](docs/results.md#grasping)."])
    return "\n".join(lines + [GRASP_END])


def speed(shipped: Shipped) -> list[str]:
    """Engine speed from the bench/ scripts' JSON, one row per measurement with the weights it used."""
    rows: list[list[str]] = []
    stale: list[str] = []
    none = "none (no model)"
    d = load(RESULTS / "bench_data.json")
    if d:
        r = d["results"]["load+point_cloud"]
        rows.append([f"load one {d['frame']['width']}×{d['frame']['height']} {d['frame']['format']} frame + its point "
                     f"cloud ({d['frame']['points']:,} points)", f"{r['median_ms']:.1f} ms median, {r['p95_ms']:.1f} "
                     f"ms p95", f"< {d['target_ms']['load+point_cloud']:g} ms", none, "`bench/bench_data.py`"])
    d = load(RESULTS / "bench_synthetic.json")
    if d:
        w = d.get("parallel_workers")
        rows.append([f"synthetic RGB-D frames per second at {'×'.join(map(str, d['resolution']))} (render + write), 1 "
                     f"worker / {w} workers", ", ".join(f"{r['domain']} {r['fps']:.2f} / {r.get(f'fps_workers_{w}', 0):.2f}"
                                                       for r in d["results"]), f"≥ {d['target_fps']:g}", none,
                     f"`{d['command'].removeprefix('python ')}`"])
    d = load(RESULTS / "bench_predictor.json")
    if d:
        for r in d["results"]:
            w = r.get("weights", "")
            wtxt = "random init" if w == "random" else f"{w}; identity not recorded"
            if r.get("model") == "sam-tiny" and shipped.input_px and r.get("input_px") != shipped.input_px:
                stale.append(f"{r['label']} at {r.get('input_px')} px (shipped input {shipped.input_px} px)")
                wtxt += " **(STALE)**"
            e, c, dc = r["embed_ms"], r["cache_hit_ms"], r["decode_ms"]
            rows.append([f"{r['label']} ({r.get('input_px')} px input): image embedding of a {r.get('frame')} frame / "
                         f"cache hit / prompt decode p50, p95 ({d['machine'].get('torch_threads')} thread, "
                         f"{dc['runs']} prompts; {dc.get('includes', '')})",
                         f"{e['mean']:.1f} ms / {c['mean']:.2g} ms / {dc['p50']:.1f}, {dc['p95']:.1f} ms",
                         f"decode p95 ≤ {d['target']['decode_p95_ms']:g} ms" if r.get("model") == "sam-tiny" else "",
                         wtxt, f"`{d['command'].removeprefix('python ')}`"])
    d = load(RESULTS / "bench_cka.json")
    if d:
        t = d["timing"]
        n_img = d.get("timing_images", d.get("n_images"))
        size = "×".join(map(str, d["frame_size"][::-1])) if d.get("frame_size") else "random"
        rows.append([f"layer-wise CKA over {n_img} {size} images vs a plain encoder forward ({d['machine'].get('cpu', '')})",
                     ", ".join(f"{k} {v['ratio_to_plain']:.2f}×" for k, v in t.items() if k != "plain forward"),
                     "calibrated ≤ 1.2×", d["model"], "`bench/bench_cka.py`"])
        mem: dict[str, list[str]] = {}
        for m in d.get("memory", []):
            mem.setdefault(m["method"], []).append(f"{m['peak_rss_growth_mb']:.0f}")
        if mem:
            ns = sorted({m["n_images"] for m in d["memory"]})
            rows.append([f"CKA peak memory growth (MB), {' → '.join(map(str, ns))} images",
                         "; ".join(f"{k} {' → '.join(v)}" for k, v in mem.items()), "", d.get("memory_model", d["model"]),
                         "`bench/bench_cka.py`"])
    d = load(RESULTS / "bench_jobs.json")
    if d:
        lat, th = d["latency"], d["throughput"]
        rows.append(["jobs: submit → claimed / → first progress",
                     f"{lat['submit_to_claimed_ms']['median']:.0f} ms / {lat['submit_to_first_progress_ms']['median']:.0f}"
                     " ms median", "", none, "`bench/bench_jobs.py`"])
        rows.append([f"jobs: {th['jobs']} trivial jobs, {d['settings']['workers']} workers",
                     f"{th['jobs_per_s']:.1f} jobs/s, {th['lost']} lost, {th['run_twice']} run twice", "", none,
                     "`bench/bench_jobs.py`"])
    d = load(RESULTS / "bench_train.json")
    if d:
        s, t = d["setup"], d["timed"]
        rows.append([f"fine-tune step, {s['batch_images']} images × {s['prompts_per_image']} prompts",
                     ", ".join(f"{k} {v['step_ms_median']:.0f} ms ({v['time_vs_lora']:.2f}×, memory "
                               f"{v['mem_vs_lora']:.2f}×)" for k, v in t.items()), "", s["model"],
                     "`bench/bench_train.py`"])
        rows.append(["trainable parameters (encoder; decoder and depth head separately)",
                     ", ".join(f"{k} {v.get('encoder', v.get('total', 0)):,}" for k, v in d["trainable_params"].items()
                               if k != "zero-shot"), "", s["model"], "`bench/bench_train.py`"])
    d = load(RESULTS / "bench_studio.json")
    if d:
        c = d["cached_click"]
        studio_w = "shipped sam-tiny and adapters; identity not recorded"
        cpu = d["machine"].get("cpu") or d["machine"].get("processor", "")
        rows.append([f"studio: cached click → masks for {', '.join(d['models'])} ({cpu}, load "
                     f"{'/'.join(f'{x:.1f}' for x in d['machine'].get('load_avg', [])) or 'n/a'})",
                     f"{c['p50_ms']:,.0f} ms p50, {c['p95_ms']:,.0f} ms p95", "", studio_w, "`bench/bench_studio.py`"])
        f = d["first_click_new_frame"]
        rows.append([f"studio: first click on a new frame, {d['wait_s']:g} s after it opens",
                     f"{f['p50_ms']:,.0f} ms p50 = {f['ratio_p50_to_cached']:.2f}× a cached click",
                     "≤ 1.5× a cached click", studio_w, "`bench/bench_studio.py`"])
        o, nc = d["frame_open_to_embeddings_ready"], d["newcomer"]
        rows.append(["studio: frame open → every model's embedding ready (background)",
                     f"{o['p50_ms'] / 1000:.1f} s p50 = {o['ratio_p50_to_cached']:.1f}× a cached click", "", studio_w,
                     "`bench/bench_studio.py`"])
        rows.append([f"studio: newcomer, start → first masks (click {d['wait_s']:g} s after the cloud shows)",
                     f"{nc['start_to_first_masks_ms'] / 1000:.1f} s (+{nc['imports_s']:.1f} s imports); the click "
                     f"itself {nc['click_to_masks_ms'] / 1000:.1f} s = {nc['ratio_to_cached_click']:.1f}× cached", "",
                     studio_w, "`bench/bench_studio.py`"])
    d = load(RESULTS / "bench_embedding.json")
    if d:
        base_ms = d["rows"][0]["embed ms"]
        rows.append([f"sam-tiny embedding variants over {d['frames']} frames ({d['rule'].replace('|', '')}; load "
                     f"{'/'.join(f'{x:.1f}' for x in d['machine'].get('load_avg', [])) or 'n/a'})",
                     "; ".join(f"{r['variant']} {r['embed ms'] / base_ms:.2f}× ({r['ships']})" for r in d["rows"]), "",
                     "shipped sam-tiny; identity not recorded", "`bench/bench_embedding.py`"])
    d = load(RESULTS / "bench_grasping.json")
    if d:
        rows.append([f"grasping trials per minute per worker ({d['settings']['robot']}, "
                     f"{' + '.join(d['settings']['models'])})",
                     ", ".join(f"{r['scenario']} {r['trials_per_min_per_worker']:.1f}" for r in d["rows"])
                     + f" (physics {min(r['physics_%'] for r in d['rows']):.0f}–"
                       f"{max(r['physics_%'] for r in d['rows']):.0f} % of the time)", "", none,
                     f"`{d['command'].removeprefix('python ')}`"])
    out = ["## Engine speed", "",
           "2 shared CPU cores unless the JSON says otherwise; each JSON records its machine and load average.", ""]
    out += [f"**STALE: made on {'; '.join(stale)}, shipped weights are {shipped.describe()}.**"] if stale else []
    out += ["Weights: per row (last but one column); rows on the shipped sam-tiny record its file, not its "
            "identity (weights not recorded).", ""]
    return out + table(["what", "result", "target", "weights", "script"], rows)


def sequences(shipped: Shipped) -> list[str]:
    """The Sequences section (scripts/sequence_tables.py)."""
    return _script("sequence_tables").section(lambda ids: stamp(shipped, ids), RESULTS / "sequences" / "sequences.json")


def _script(name: str):
    """scripts/<name>.py (a section's tables), loaded from this file's folder."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, Path(__file__).with_name(f"{name}.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def signals(shipped: Shipped) -> list[str]:
    """The Failure signals section (scripts/signal_tables.py)."""
    return _script("signal_tables").section(lambda ids: stamp(shipped, ids), RESULTS / "signals" / "summary.json")


def backends(shipped: Shipped) -> list[str]:
    """The CPU backends of the image embedding (bench/bench_backends.py): time, GFLOP/s and mask quality per backend."""
    d = load(RESULTS / "bench_backends.json")
    out = ["## CPU backends", ""]
    if not d:
        return out + ["Not measured yet: `python bench/bench_backends.py` writes `bench/results/bench_backends.json`."]
    load_avg = "/".join(f"{x:.1f}" for x in d["machine"].get("load_avg", [])) or "n/a"
    out += [f"`{d['command'].removeprefix('python ')}` on {d['cpu']} (load average {load_avg} at the start; every "
            "backend timed round-robin in the same process, so the ratios hold though the machine is shared). "
            f"Quality: point mIoU on {d['test_frames']} demo test frames ({', '.join(d['domains'])}), the model's "
            f"default upscale. A backend ships when faster than torch with at most {d['rule_miou_loss']:g} mIoU lost. "
            "sam-tiny rows: the shipped weights (identity not recorded); ViT-B rows: random weights, time only "
            "(when Meta's `SamPredictor` is timed too, both run the same weights: Meta's init, loaded into ours). "
            "The studio's default stays torch with merged adapters; `--backend openvino` / `onnxruntime` selects "
            "the exported encoder, `--backend onnxruntime-int8` its dynamic-int8 version (docs/export.md).", ""]
    f = lambda v, fmt: "" if v is None else format(v, fmt)  # noqa: E731
    meta = [r for r in d["rows"] if r.get("time vs Meta") is not None]
    rows = [[r["model"], r["backend"], f(r["embed ms"], ".0f"), f(r["speed vs torch"], ".2f") + "×",
             f(r["GFLOP/s"], ".1f"), f(r["max |emb - torch|"], ".2g")]
            + ([f(r.get("time vs Meta"), ".2f"), f(r.get("max |emb - Meta|"), ".2g")] if meta else [])
            + [f(r["point mIoU"], ".3f"), f(r["d point mIoU"], "+.3f"),
               "n/a" if r["point mIoU"] is None else ("yes" if r["ships"] else "no")] for r in d["rows"]]
    out += table(["model", "backend", "embed ms", "vs torch", "GFLOP/s", "max abs emb diff"]
                 + (["time / Meta's", "max abs emb diff vs Meta"] if meta else [])
                 + ["point mIoU", "Δ mIoU", "passes the rule"], rows)
    notes = [f"{r['model']}: {r['note']}" for r in d["rows"] if r.get("note")]
    return out + [""] + [f"- {n}" for n in notes] + _meta_goal(meta)


def _meta_goal(meta: list[dict]) -> list[str]:
    """Issue #39's goal, read off the rows timed against Meta's SamPredictor: our best backend in at most half of
    Meta's `set_image` time on the same weights and machine."""
    ours = [r for r in meta if not r["backend"].startswith("Meta ")]
    if not ours:
        return []
    best = min(ours, key=lambda r: r["time vs Meta"])
    verdict = "met" if best["time vs Meta"] <= 0.5 else "not met"
    return ["", f"Goal (issue #39: {best['model']} embedding in at most 0.5× the time of Meta's `SamPredictor."
                f"set_image` on the same weights): **{verdict}**: the fastest backend, {best['backend']}, takes "
                f"{best['time vs Meta']:.2f}× Meta's time (ours with the runtime's preprocessing, Meta's with its own)."]


def effort(shipped: Shipped, path: Path = RESULTS / "effort" / "summary.json") -> list[str]:
    """Annotation effort (RITM clicks to 85 / 90 % IoU) on the study's test splits, with the paired tests."""
    d = load(path)
    out = ["## Annotation effort", ""]
    if not d or not d.get("domains"):
        return out + [f"No `{rel(path)}` yet: run `python -m bench.bench_effort`."]
    done = d.get("complete") or {}
    partial = [k for k in d["domains"] if not done.get(k)]
    out += ["`python -m bench.bench_effort`: the RITM click protocol (click 1 at the object's farthest "
            "interior point, each next click at the deepest pixel of the deeper error region, previous logits as "
            f"`mask_input`, at most {d['max_clicks']} clicks; an object that never reaches the IoU counts "
            f"{d['max_clicks']}) on the study's test splits; every object of a row was run by every model. No "
            "decoder-only adapter ships, so the rows are the shipped adapters. Records per object (clicks, IoU after "
            f"each): `{rel(path.parent)}/<domain>/instances.jsonl`.", ""]
    if partial:
        out += [f"**PARTIAL: {', '.join(partial)} still running (rows hold the objects done so far).**", ""]
    out += stamp(shipped, {d["base_identity"]}) + [""]
    rows = []
    for dom, s in d["domains"].items():
        for m, st in s["overall"].items():
            at = st["miou_at"]
            rows.append([dom, m, str(st["n"]), f"{st['noc85']:.2f}", f"{st['noc90']:.2f}", str(st["fail90"]),
                         f3(at[0]), f3(at[2]), f3(at[4]), f3(at[-1])])
    out += table(["domain", "model", "objects", "NoC@85", "NoC@90", f"never 90 % in {d['max_clicks']}", "mIoU@1",
                  "mIoU@3", "mIoU@5", f"mIoU@{d['max_clicks']}"], rows)
    out += ["", "Reading (generated from the JSON): " + effort_reading(d)]
    return _effort_tests(d, out) + everything_speed()


def everything_speed(path: Path = RESULTS / "bench_everything.json") -> list[str]:
    """Segment everything against Meta's generator, same embedding and parameters (bench_everything.py)."""
    d = load(path)
    if not d:
        return []
    r = d["rows"][0]
    cfg = d["config"]
    return ["", "### Segment everything", "",
            f"`python -m bench.bench_everything` on the {r['what']} with the shipped sam-tiny, a "
            f"{cfg['points_per_side']} x {cfg['points_per_side']} grid, filters {cfg['pred_iou_thresh']} / "
            f"{cfg['stability_score_thresh']}, {d['machine'].get('torch_threads')} torch thread(s), median of "
            f"{d['repeats']} alternating runs on `{d['machine'].get('cpu')}`: this project's generator "
            f"{r['ours s']:.1f} s, Meta's `SamAutomaticMaskGenerator` {r['Meta s']:.1f} s on the same embedding "
            f"(Meta / ours = {r['Meta / ours']:.2f}); masks {r['masks (ours / Meta)']}, the least IoU of two paired "
            f"masks {r['min mask IoU']:.3f}."]


def effort_reading(d: dict) -> str:
    """The plain reading of the effort summary: significant savings (Holm), and where mIoU peaks over clicks."""
    sig = [t for t in d["tests"] if t["significant"]]
    curves = [s["overall"][m]["miou_at"] for s in d["domains"].values() for m in s["overall"]]
    falls = all(c[-1] < max(c) - 0.02 for c in curves)
    peaks = sorted({s["overall"][m]["miou_at"].index(max(s["overall"][m]["miou_at"])) + 1
                    for s in d["domains"].values() for m in s["overall"]})
    return (("; ".join(f"{t['model']} saves {t['saved']:.1f} clicks per object on {t['domain']} to "
                         f"{round(t['threshold'] * 100)} % (Holm p = {t['p_holm']:.3g})" for t in sig)
               if sig else "no model saves clicks against zero-shot beyond the Holm-corrected α so far")
            + f". mIoU peaks after {'–'.join(str(k) for k in (peaks[0], peaks[-1]))} clicks"
            + (" and then falls for every model: sam-tiny's refinement from its own previous logits drifts over long "
               "click sequences, so NoC is decided by the first few clicks." if falls else "."))


def _effort_tests(d: dict, out: list[str]) -> list[str]:
    """The paired tests' table (clicks saved against the reference, Wilcoxon, Holm) appended to `out`."""
    trows = [[t["domain"], t["model"], f"{round(t['threshold'] * 100)} %", str(t["n"]), f"{t['saved']:+.2f}",
              f"{t['fewer']} / {t['more']}", f"{t['p']:.3g}", f"{t['p_holm']:.3g}",
              "**yes**" if t["significant"] else "no"] for t in d["tests"]]
    out += ["", f"Clicks saved per object against {d['reference']} (mean NoC difference; Wilcoxon signed-rank over "
                f"the objects, {d['family']}, α = {d['alpha']}):", ""]
    return out + table(["domain", "model", "IoU", "objects", "clicks saved", "fewer / more", "p", "p (Holm)",
                        "significant"], trows)


# ---------------------------------------------------------------------------------------------------- documents
def results_doc(shipped: Shipped) -> str:
    parts = [["# Measured results", "",
              "Written by `scripts/readme_tables.py` from the JSON that the scripts in `bench/` and the training "
              "scripts wrote; do not edit by hand (`python scripts/readme_tables.py` rewrites it, `--check` tells "
              "whether it is current; see [maintaining.md](maintaining.md)).", "",
              f"Shipped weights: {shipped.describe()}; see "
              "[the model card](../backend/models/weights/MODEL_CARD.md). Every table names the weights it ran on; "
              "a table made on other weights is marked **STALE** right above it.", "",
              "- [sam-tiny zero-shot quality](#sam-tiny-zero-shot-quality)", "- [Shipped adapters](#shipped-adapters)",
              "- [Layer-wise domain CKA](#layer-wise-domain-cka)", "- [Experiment suite](#experiment-suite)",
              "- [Annotation effort](#annotation-effort)", "- [Failure signals](#failure-signals)",
              "- [Grasping](#grasping)", "- [Sequences](#sequences)",
              "- [Engine speed](#engine-speed)", "- [Studio interaction](#studio-interaction)",
              "- [CPU backends](#cpu-backends)"],
             quality(shipped), adapters(shipped), cka(shipped), experiments(shipped), effort(shipped),
             signals(shipped), grasping(shipped), sequences(shipped), speed(shipped), _script("studio_tables").section(),
             backends(shipped)]
    return "\n\n".join("\n".join(p).strip("\n") for p in parts) + "\n"


def readme_block(shipped: Shipped) -> str:
    """README's results block: what the shipped adapters are, their weights stamp, and the links to the tables."""
    s = load(WEIGHTS / "adapters" / "SUMMARY.json") or {}
    lora = s.get("lora") or {}
    steps, source = lora.get("steps"), str(lora.get("settings") or "")
    how = (f"the study's settings, `{source}`: {lora.get('batch_images')} image per step, lr {lora.get('lr'):g}"
           if source.endswith("settings.json") else "settings from the script's flags")
    synthetic = load(RESULTS / "experiments" / "synthetic" / "suite.json")
    stale = bool(synthetic) and stamp(shipped, recorded_ids(synthetic))[0].startswith("**STALE")
    return "\n".join([BEGIN, "The shipped adapters (one training run of "
                             f"{steps} steps each at {how}: a demo, not the experiment) against sam-tiny zero-shot on "
                             "each domain's test split: [docs/results.md](docs/results.md#shipped-adapters).",
                       *adapters(shipped, headline=True),
                       *_effort_headline(),
                       *_script("signal_tables").headline(RESULTS / "signals" / "summary.json"),
                       "Every measured table (zero-shot quality, CKA, the study, the five-seed `synthetic` suite"
                       + (" (**STALE**: retired weights, superseded by the study)" if stale else "")
                       + ", grasping, speed), each stamped with its weights (a table made on retired weights is "
                       "marked STALE until it is rerun): [docs/results.md](docs/results.md), "
                       "written by `scripts/readme_tables.py`.", END])


def _effort_headline(path: Path = RESULTS / "effort" / "summary.json") -> list[str]:
    """README's two sentences on annotation effort (from the effort summary), or nothing before it exists."""
    d = load(path)
    if not d or not d.get("domains"):
        return []
    n = sum(s["objects"] for s in d["domains"].values())
    partial = not all((d.get("complete") or {}).values())
    return [f"Annotation effort (RITM clicks to 85 / 90 % IoU, {n} objects of the study's test splits"
            + (", a partial run" if partial else "") + "): " + effort_reading(d)
            + " Tables and tests: [docs/results.md](docs/results.md#annotation-effort)."]


def study_summary(shipped: Shipped, folder: Path | None = None) -> list[str]:
    """The study's summary lines: how far it is and what each of its questions shows per domain; the results doc
    prints them at the head of the study's section."""
    folder = folder or RESULTS / "experiments" / "study"
    suite, tabs = load(folder / "suite.json") or {}, load(folder / "tables.json") or {}
    lines: list[str] = []
    f = tabs.get("_findings")
    if suite and f:
        done = sum(1 for c in (folder / "cells").glob("*.json") if load(c).get("base") == suite.get("base"))
        stale = stamp(shipped, recorded_ids(suite))
        total = suite.get("n_cells")
        lines += [f"What the study shows{' so far' if total is None or done < total else ''} ({done} of "
                  f"{total or '?'} cells; {f['rule']}; "
                  f"family of {f['family_size']}; every number from `{rel(folder / 'tables.json')}`):", "",
                  *[f"- {q['statement']}" for q in f["questions"]],
                  *[f"- {x}" for x in (_family_sentence(tabs[k]) for k in ("main", "ablation") if tabs.get(k)) if x],
                  *[f"- {x}" for x in [_moved_sentence(tabs.get("_moved") or {})] if x],
                  "", *stale,
                  "Tables, tests and the blocks that moved: below."]
    else:
        lines += ["The study has no tables yet: [docs/results.md](docs/results.md#suite-study) shows its progress."]
    return lines


def with_block(readme: str, block: str, begin: str = BEGIN, end: str = END) -> str:
    if begin not in readme or end not in readme:
        raise SystemExit(f"README.md has no {begin} ... {end} block")
    head, rest = readme.split(begin, 1)
    return head + block + rest.split(end, 1)[1]


def atomic_write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 when a file is out of date")
    a = ap.parse_args(argv)
    shipped = Shipped()
    readme = with_block(README.read_text(encoding="utf-8"), readme_block(shipped))
    readme = with_block(readme, grasping_block(shipped), GRASP_BEGIN, GRASP_END)
    want = {DOC: results_doc(shipped), README: readme}
    stale = [p for p, text in want.items() if not p.exists() or p.read_text(encoding="utf-8") != text]
    if a.check:
        for p in stale:
            print(f"{rel(p)} is out of date: run python scripts/readme_tables.py", file=sys.stderr)
        return 1 if stale else 0
    for p in stale:
        atomic_write(p, want[p])
        print(f"wrote {rel(p)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Label-free failure signals, validated against ground truth: Spearman rho with IoU and precision@k of the worst 10 %.

    nice -n 5 python -m bench.bench_signals                 # collect (resumes per domain), then the report
    python -m bench.bench_signals --report                  # only the report, from the rows collected so far

Domains: the study's three test splits (datasets/study/{tabletop,textureless,transparent}) and two demo domains
(`clutter`, `bin`) rendered afresh with a seed no shipped adapter trained on (every frame of them is held out).
Models: sam-tiny zero-shot and the shipped LoRA, RepSAM-RGB and RepSAM adapters. Prompt: one point per object, its
farthest interior point (the click protocol's first click; SAM's best of three masks, upscaled bilinearly as
SAM does: sam-tiny's colour-guided refinement is left out of every decode here, to keep the CPU cost modest). Instances are capped per
domain and model (`--max-instances`) so the run stays cheap on a shared CPU. Frames are taken
round robin over the domains; rows go to bench/results/signals/<domain>.jsonl after every frame (a stopped run
resumes); the report (bench/results/signals/summary.json, printed as tables) scores every
signal and the leave-one-domain-out combination per domain (bootstrap CIs over instances) and decides whether the
combination ships as the Failures tab's default ranking (backend/evaluation/failure_ranking.json).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

from backend.atomic import atomic_write_json, atomic_write_text
from backend.evaluation.failure_ranking import RANKING_FILE
from backend.evaluation.signal_validation import COMBINED, validate
from backend.evaluation.signals import SIGNALS
from bench._common import RESULTS, cpu_name, machine_info, table, write_result
from bench.bench_effort import MODELS, ROOT, study_root, weights

OUT = RESULTS / "signals"
STUDY = ("tabletop", "textureless", "transparent")
DEMO = ("clutter", "bin")
DEMO_SEED = 37  # the shipped adapters trained on seed-0 renders: these scenes are new to every model
DEMO_FRAMES = 2


def read_rows(domain: str) -> list[dict[str, Any]]:
    path = OUT / f"{domain}.jsonl"
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def load_predictors() -> dict[str, Any]:
    """One `SamPredictor` per model of the bench (zero-shot and the shipped adapters)."""
    from backend.models.loading import load_model
    from backend.models.predictor import SamPredictor

    preds = {}
    for label, spec in MODELS.items():
        handle = load_model(str(ROOT / spec) if "/" in spec else spec)
        preds[label] = SamPredictor(handle, adapter=handle.active_adapter)
    return preds


def collect_frame(domain: str, ds: Any, index: int, preds: dict[str, Any], *, max_instances: int) -> int:
    """Add frame `index` of `ds` to the domain's rows (every model, objects until `max_instances` in all).

    The rows are rewritten to bench/results/signals/<domain>.jsonl after every frame, so a stopped run resumes at
    the next frame. Returns the domain's objects so far."""
    from backend.evaluation.signal_run import labelled_signals

    rows = read_rows(domain)
    objects = len({(r["frame_index"], r["instance_id"]) for r in rows})
    if objects >= max_instances or index in {r["frame_index"] for r in rows} or index >= len(ds):
        return objects
    new = labelled_signals(preds, ds[index], frame_id=str(ds.ids[index]), max_instances=max_instances - objects,
                           refine=False)
    rows += [{"domain": domain, "frame_index": index, **r} for r in new]
    atomic_write_text(OUT / f"{domain}.jsonl", "".join(json.dumps(r) + "\n" for r in rows))
    objects += len({r["instance_id"] for r in new})
    print(f"{domain}: frame {index}: {objects} objects", file=sys.stderr, flush=True)
    return objects


def report(domains: tuple[str, ...], *, n_boot: int, max_frames: int = 8, max_instances: int = 20) -> dict[str, Any]:
    rows = [r for d in domains for r in read_rows(d)]
    res = validate(rows, n_boot=n_boot)
    counts = {d: {"rows": len(read_rows(d)), "objects": len({(r["frame_index"], r["instance_id"]) for r in read_rows(d)}),
                  "frames": len({r["frame_index"] for r in read_rows(d)})} for d in domains}
    return {**weights(), "machine": machine_info(), "cpu": cpu_name(), "models": MODELS, "study_domains": list(STUDY),
            "demo_domains": list(DEMO), "demo_seed": DEMO_SEED, "prompt": "farthest interior point (click 1)",
            "upscale": "bilinear (no guided refinement)",
            "n_boot": n_boot, "counts": counts, "max_frames": max_frames, "demo_frames": DEMO_FRAMES,
            "max_instances": max_instances,
            "complete": {d: counts[d]["objects"] >= max_instances or counts[d]["frames"] >= (
                max_frames if d in STUDY else DEMO_FRAMES) for d in domains}, **res}


def print_report(res: dict[str, Any]) -> None:
    names = [*SIGNALS, COMBINED]
    rows = []
    for d, e in res["domains"].items():
        for s in names:
            v = e["signals"].get(s)
            if v is None:
                continue
            rows.append({"domain": d, "n": e["n"], "signal": s, "rho": v["rho"],
                         "rho 95% CI": f"{v['rho_ci'][0]:.2f}..{v['rho_ci'][1]:.2f}", "P@10%": v["p_at_k"],
                         "P@10% CI": f"{v['p_at_k_ci'][0]:.2f}..{v['p_at_k_ci'][1]:.2f}", "valid": v["n_valid"]})
    print(table(rows, ["domain", "n", "signal", "rho", "rho 95% CI", "P@10%", "P@10% CI", "valid"]))
    print(f"\ncombination beats predicted IoU on {res['wins']} of {res['n_domains']} domains: "
          f"{'ships' if res['ship_combination'] else 'does not ship'}")


def write_ranking(res: dict[str, Any]) -> Path:
    """The Failures tab's default ranking: the combination when it was validated to beat predicted IoU."""
    ranking = {"ranking": COMBINED if res["ship_combination"] else "predicted_iou",
               "combination": res["combination"] if res["ship_combination"] else None,
               "wins": res["wins"], "n_domains": res["n_domains"], "validated_by": "bench/results/signals/summary.json",
               "rule": res["rule"]}
    return atomic_write_text(RANKING_FILE, json.dumps(ranking, indent=1) + "\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--report", action="store_true", help="only the report, from the rows collected so far")
    ap.add_argument("--domain", action="append", choices=STUDY + DEMO, help="collect only these (repeatable)")
    ap.add_argument("--max-frames", type=int, default=8, help="test frames per study domain at most")
    ap.add_argument("--max-instances", type=int, default=20, help="objects per domain (each seen by every model)")
    ap.add_argument("--redo", action="store_true", help="collect the domains again from scratch")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (the machine is shared)")
    ap.add_argument("--boot", type=int, default=500, help="bootstrap resamples")
    a = ap.parse_args(argv)
    domains = STUDY + DEMO
    if not a.report:
        import torch

        from backend.data import open_dataset
        from backend.data.synthetic.generate import generate

        torch.set_num_threads(a.threads)
        OUT.mkdir(parents=True, exist_ok=True)
        if a.redo:
            for d in a.domain or domains:
                (OUT / f"{d}.jsonl").unlink(missing_ok=True)
        preds = load_predictors()
        with tempfile.TemporaryDirectory() as tmp:
            sets = {}
            for d in a.domain or domains:
                if d in STUDY:
                    sets[d] = open_dataset(study_root((d,)) / d, split="test")
                else:
                    sets[d] = open_dataset(generate(d, DEMO_FRAMES, Path(tmp) / d, seed=DEMO_SEED, width=640,
                                                    height=480))
            # round robin, one frame of every domain per round, so a stopped run leaves every domain with rows
            for index in range(max(a.max_frames, DEMO_FRAMES)):
                for d, ds in sets.items():
                    if index < (a.max_frames if d in STUDY else DEMO_FRAMES):
                        collect_frame(d, ds, index, preds, max_instances=a.max_instances)
    res = report(domains, n_boot=a.boot, max_frames=a.max_frames, max_instances=a.max_instances)
    path = write_result("signals/summary", res)
    print_report(res)
    if res["n_domains"]:
        print(f"wrote {path.relative_to(ROOT)} and {write_ranking(res).relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

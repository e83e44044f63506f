"""Train the LoRA, RepSAM and RepSAM-RGB adapters of sam-tiny that ship in the repo (one command, reproducible).

    .venv/bin/python scripts/train_shipped_adapters.py [--steps 300] [--frames 40] [--only repsam-rgb] [--eval-only]

1. Renders the synthetic domains into datasets/synth/<domain> if missing (seed 0).
2. Measures domain CKA of the shipped sam-tiny between `natural` and the mix of the six robotic domains and plans
   RepSAM's ranks from it (regimes rule, ranks 16/8/4); the report goes to bench/results/cka/shipped_mix.json.
3. Fine-tunes, on the training splits of all six robotic domains:
   - LoRA: uniform r = 8, RGB only, no edge loss (the paper's baseline);
   - RepSAM: the CKA rank plan, gated depth fusion, edge loss lambda = 0.5;
   - RepSAM-RGB: the same rank plan and edge loss without depth (separates the rank plan from depth fusion in the
     grasping table).
   Steps, batch and each method's learning rate come from the study's settings file
   (bench/results/experiments/study/settings.json, written by the study's lr stage: {"steps", "batch_images",
   "lr": {"lora": .., "repsam": ..}, "decoder_lr", "source"}) when it exists, so the shipped adapters use the study's LoRA and RepSAM settings; otherwise from the
   flags (the defaults the adapters were first trained with), and SUMMARY.json says which.
4. Copies each run folder (config, PEFT adapter, depth head, metrics; not the optimizer checkpoint) to
   backend/models/weights/adapters/{lora,repsam,repsam-rgb}/, then evaluates zero-shot and the adapters on each domain's test
   split and writes backend/models/weights/adapters/SUMMARY.json (with the base weights' pretraining step: the
   studio labels the adapters stale when the shipped sam-tiny weights change).
--eval-only skips steps 2-4 and re-evaluates the shipped adapters (their metrics.json evaluation and SUMMARY.json's
test scores) with the current evaluator: for a change in how masks are scored or upscaled, not in the weights
(training does not depend on the evaluator; nothing selects checkpoints by it).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

from backend.analysis.allocation import plan_ranks  # noqa: E402
from backend.analysis.layer_shift import analyze_layers  # noqa: E402
from backend.data import open_dataset  # noqa: E402
from backend.data.synthetic import generate  # noqa: E402
from backend.models.embedded import WEIGHTS_DIR, embedded_metrics, load_embedded  # noqa: E402
from backend.training.config import AdapterConfig, DepthConfig, FinetuneConfig, LossConfig  # noqa: E402
from backend.training.evaluator import evaluate  # noqa: E402
from backend.training.model import AdaptedSAM  # noqa: E402
from backend.training.run import load_run, read_config, run_paths  # noqa: E402
from backend.training.trainer import finetune, validation_eval  # noqa: E402
from backend.atomic import atomic_write_json  # noqa: E402
from bench._common import table  # noqa: E402

DOMAINS = ("tabletop", "transparent", "clutter", "bin", "sequence", "textureless")
ADAPTERS = ("lora", "repsam", "repsam-rgb")
STUDY_SETTINGS = ROOT / "bench" / "results" / "experiments" / "study" / "settings.json"


def study_settings(path: Path, *, steps: int, batch_images: int, lr: float) -> dict:
    """Training settings of the shipped adapters: the study's (when its settings file exists) or the flags'.

    Returns:
        {"steps": int, "batch_images": int, "lr": {"lora": float, "repsam": float}, "decoder_lr": float | None
        (the study's positive-control rate, at which every mask decoder trains), "source": str}.
    """
    if path.exists():
        d = json.loads(path.read_text())
        missing = {"steps", "batch_images", "lr"} - set(d)
        if missing or not {"lora", "repsam"} <= set(d["lr"]):
            raise SystemExit(f"{path} must hold steps, batch_images and lr.lora / lr.repsam; it lacks "
                             f"{sorted(missing) or 'an lr entry'}: rewrite it from the study, or delete it to use the flags")
        return {"steps": int(d["steps"]), "batch_images": int(d["batch_images"]),
                "lr": {k: float(d["lr"][k]) for k in ("lora", "repsam")},
                "decoder_lr": None if d.get("decoder_lr") is None else float(d["decoder_lr"]),
                "source": str(path.relative_to(ROOT) if path.is_relative_to(ROOT) else path)}
    return {"steps": steps, "batch_images": batch_images, "lr": {"lora": lr, "repsam": lr}, "decoder_lr": None,
            "source": "flags (no study settings file yet)"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--frames", type=int, default=40, help="frames rendered per domain")
    ap.add_argument("--synth", type=Path, default=ROOT / "datasets" / "synth")
    ap.add_argument("--workspace", type=Path, default=ROOT / "sessions")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--lr", type=float, default=1e-4, help="learning rate when there is no study settings file")
    ap.add_argument("--settings", type=Path, default=STUDY_SETTINGS, help="the study's settings file")
    ap.add_argument("--only", default=",".join(ADAPTERS),
                    help="comma-separated adapters to (re)train, e.g. repsam-rgb; the others are kept")
    ap.add_argument("--eval-only", action="store_true", help="re-evaluate the shipped adapters; train nothing")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    for d in (*DOMAINS, "natural"):
        if not (a.synth / d / "metadata.json").exists():
            generate(d, a.frames, a.synth / d, seed=0, progress=True)
    if a.eval_only:
        summary = json.loads((WEIGHTS_DIR / "adapters" / "SUMMARY.json").read_text())
        if summary.get("weights_step") != (embedded_metrics() or {}).get("step"):
            raise SystemExit("--eval-only: the shipped adapters were trained on other sam-tiny weights "
                             f"(step {summary.get('weights_step')}); train them again (without --eval-only)")
        for key in ADAPTERS:
            run_dir = WEIGHTS_DIR / "adapters" / key
            if not (run_dir / "metrics.json").exists():
                continue
            metrics = json.loads((run_dir / "metrics.json").read_text())
            metrics["eval"] = validation_eval(load_run(run_dir), read_config(run_dir)).to_dict()
            atomic_write_json(run_dir / "metrics.json", metrics)
        evaluate_and_summarise(summary, a.synth)
        return
    only = tuple(k.strip() for k in a.only.split(",") if k.strip())
    if not only or set(only) - set(ADAPTERS):
        raise SystemExit(f"--only must name some of {ADAPTERS}, got {a.only!r}")
    settings = study_settings(a.settings, steps=a.steps, batch_images=2, lr=a.lr)
    print("settings:", settings)
    sam = load_embedded("sam-tiny")
    mix = [f for d in DOMAINS for f in open_dataset(a.synth / d, split="train").iter_frames(range(8))]
    report = analyze_layers(sam, a.synth / "natural", mix, n_images=min(40, len(mix)), seeds=5,
                            tokens_per_image=64)
    (ROOT / "bench" / "results" / "cka").mkdir(parents=True, exist_ok=True)
    report.save(ROOT / "bench" / "results" / "cka" / "shipped_mix.json")
    plan = plan_ranks(report, "regimes")
    print("RepSAM plan:", plan.ranks, "trainable encoder params", plan.trainable_params)
    data = ";".join(str(a.synth / d) for d in DOMAINS)
    common = dict(workspace=str(a.workspace), model="sam-tiny", weights="embedded", dataset=data,
                  steps=settings["steps"], batch_images=settings["batch_images"], seed=42, train_split="train",
                  val_split="test", decoder_lr=settings["decoder_lr"])
    runs = {
        "lora": FinetuneConfig(run_name="shipped-lora", adapter=AdapterConfig(method="lora", rank=8),
                               depth=DepthConfig(enabled=False), loss=LossConfig(edge_weight=0.0),
                               lr=settings["lr"]["lora"], **common),
        "repsam": FinetuneConfig(run_name="shipped-repsam", adapter=AdapterConfig.from_plan(plan),
                                 depth=DepthConfig(enabled=True), loss=LossConfig(edge_weight=0.5),
                                 lr=settings["lr"]["repsam"], **common),
        "repsam-rgb": FinetuneConfig(run_name="shipped-repsam-rgb", adapter=AdapterConfig.from_plan(plan),
                                     depth=DepthConfig(enabled=False), loss=LossConfig(edge_weight=0.5),
                                     lr=settings["lr"]["repsam"], **common),
    }
    runs = {k: v for k, v in runs.items() if k in only}
    from backend.models.identity import base_identity

    summary_path = WEIGHTS_DIR / "adapters" / "SUMMARY.json"
    old = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    summary = {"weights_step": (embedded_metrics() or {}).get("step"), "base": base_identity("sam-tiny", "embedded"),
               "plan": {str(k): v for k, v in plan.ranks.items()}}
    if old.get("base") == summary["base"] and old.get("plan") == summary["plan"]:
        summary.update({k: old[k] for k in ADAPTERS if k in old and k not in only})  # the adapters kept as they are
    elif set(only) != set(ADAPTERS):
        raise SystemExit(f"--only {a.only}: the kept adapters were trained on other base weights or another rank "
                         "plan; retrain all of them (drop --only)")
    for key, cfg in runs.items():
        shutil.rmtree(run_paths(cfg).root, ignore_errors=True)  # always a fresh run on the current weights
        res = finetune(cfg, progress=lambda ev: print(f"\r{key} step {ev.step}/{ev.total} loss {ev.loss:.3f}",
                                                      end="") if ev.phase == "train" else None)
        print()
        out = WEIGHTS_DIR / "adapters" / key
        if out.exists():
            shutil.rmtree(out)
        out.mkdir(parents=True)
        for name in ("config.json", "metrics.json", "train_log.jsonl", "depth_head.safetensors"):
            if (res.run_dir / name).exists():
                shutil.copy2(res.run_dir / name, out / name)
        shutil.copytree(res.run_dir / "adapter", out / "adapter")
        summary[key] = {"trainable": res.trainable, "steps": res.steps_done, "lr": cfg.lr,
                        "batch_images": cfg.batch_images, "settings": settings["source"]}
    evaluate_and_summarise(summary, a.synth)


def evaluate_and_summarise(summary: dict, synth: Path) -> None:
    """Evaluate zero-shot and every shipped adapter on each domain's test split; write SUMMARY.json."""
    # per-domain test-split evaluation of zero-shot and both adapters, same deterministic prompts
    tests = {d: str(synth / d) for d in DOMAINS}
    models = {"zero-shot": AdaptedSAM(load_embedded("sam-tiny"), None, method="zero-shot")}
    models |= {k: load_run(WEIGHTS_DIR / "adapters" / k) for k in ADAPTERS
               if (WEIGHTS_DIR / "adapters" / k / "config.json").exists()}
    rows = []
    for key, model in models.items():
        ev = evaluate(model, tests, split="test")
        summary.setdefault(key, {})["test"] = {d: {p: r[p] for p in ("point", "box")} | {"n_instances": r["n_instances"]}
                                               for d, r in ev.datasets.items()} | {"overall": ev.overall}
        rows.append({"model": key, **{d: round(ev.datasets[d]["point"]["miou"], 3) for d in DOMAINS},
                     "mean": round(ev.overall["point"]["miou"], 3), "box mean": round(ev.overall["box"]["miou"], 3)})
    print("test-split point mIoU (farthest interior point):")
    print(table(rows, ["model", *DOMAINS, "mean", "box mean"]))
    summary["mask_refine"] = ev.datasets[DOMAINS[0]].get("mask_refine")  # how the test masks were upscaled
    atomic_write_json(WEIGHTS_DIR / "adapters" / "SUMMARY.json", summary)


if __name__ == "__main__":
    main()

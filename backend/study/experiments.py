"""The experiment suites: methods x domains x seeds on one base model at equal trainable-parameter budgets.

    python -m backend.study --suite smoke        # 1 toy domain, 1 seed, a few steps (tests run it)
    python -m backend.study --data-root datasets/study --pilot <out>/pilot/pilot.json   # the study
    python -m backend.study --suite synthetic --data-root datasets/synth
    python -m backend.study --suite study --workers 2             # cells as jobs on 2 local workers
    python -m backend.study --suite paper --data-root /data/bench --model sam-vit-h \
        --weights /ckpt/sam_vit_h_4b8939.pth --device cuda --executor ray --ray-address auto [--dry-run]

The `study` suite (the default; design "study", see `variants`) is docs/design.md's protocol: the positive control
decoder-only beside every encoder adapter, steps from the pilot (`--pilot`, recorded as `steps_source` in
suite.json), a learning rate per method chosen on the validation split before the cells (backend.study.stages:
<out>/lr/, <out>/lr.json), VeRA in its own configuration, test splits of at least `min_test_frames`, per-instance
scores kept for the frame bootstrap, one seed's adapters kept (<out>/adapters/) for the paired CKA of base vs
adapted per block (<out>/moved/). Its cost arithmetic is written above SUITES in backend/study/suite.py, which
defines the suites; this module runs them.

Per domain, RepSAM's ranks come from the measured domain CKA between the source domain (natural images) and the
domain's training frames (backend.analysis), through `plan_ranks`; DoRA's, AdaLoRA's and the bottleneck adapter's
size knob is matched to the encoder budget of that plan (`match_budget`), and so is LoRA's in the classic design
(the study's LoRA row is uniform r 8, the pilot's); VeRA runs in its own configuration (`cell_adapter`). Each cell
(variant, domain, seed) writes its own JSON under <out>/cells/ and is skipped when present and made on the same
base weights (their sha256 is recorded), so an interrupted suite resumes, and cells of older weights (or another
adapter, lr, steps, data cap: `cell_key`) are redone rather than mixed in. Tables (main, RGB-only, ablations,
significance) are written as markdown and JSON by backend.study.tables.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from backend.data.imageio import write_json
from backend.errors import ConfigError, DatasetError, JobError

from backend.study.plans import cell_state, domain_target_floor, suite_plans
from backend.study.suite import (SUITES, SuiteConfig, Variant, base_identity, cell_key, domain_data, suite_cells,
                                 suite_rows, write_suite_header)

__all__ = ["run_suite", "run_cell", "rewrite_tables", "build_parser", "suite_from_args", "same_config_cell", "main"]


def same_config_cell(out: Path, cfg, domain: str, seed: int, base_id: str, *, skip: Path | None = None
                     ) -> dict[str, Any] | None:
    """A current cell of another row in <out>/cells/ that trained exactly `cfg` (same `cell_key`: adapter, rates,
    steps, data, depth, loss) on `domain` with `seed` and these weights; None when there is none. The trainer is
    deterministic for a config and seed, so such a row's result is that cell's, not worth training again."""
    key = cell_key(cfg)
    for p in sorted((Path(out) / "cells").glob(f"*__{domain}__s{seed}.json")):
        if skip is not None and p.resolve() == Path(skip).resolve():
            continue
        try:
            c = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if c.get("base") == base_id and c.get("domain") == domain and c.get("seed") == seed and c.get("config") == key:
            return c
    return None


def run_cell(suite: SuiteConfig, variant: Variant, domain: str, seed: int, *, out: Path,
             data_root: Path | None = None, base_id: str | None = None, threads: int | None = None,
             device: str | None = None, keep_runs: bool = False, progress=None,
             lrs: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run one cell (or return it when its JSON is current) and write <out>/cells/<cell>.json atomically.

    A cell whose run folder holds a checkpoint (an interrupted attempt) resumes from it.

    Args:
        suite: the suite the cell belongs to; variant / domain / seed: the cell.
        out: the suite folder; data_root: folder with one dataset per domain.
        base_id: the suite's base identity (computed when None); threads: torch CPU threads; device: torch device.
        keep_runs: keep the run folder (adapter) after the cell JSON is written.
        progress: `backend.training.trainer.finetune`'s progress callback (returning False stops the run).
        lrs: the lr stage's choice (default: <out>/lr.json when it exists, else every cell at `suite.lr`).

    Returns:
        The cell record, with "ran": True when it was computed now, False when it was already current, and
        "completed": False when `progress` stopped it (no JSON written then). A cell whose exact config another
        row already trained here (`same_config_cell`) is written from that cell, with "same_as": that row.
    """
    from backend.study.stages import compact_eval, keep_cell_adapter
    from backend.training.trainer import finetune

    out = Path(out)
    base_id = base_id or base_identity(suite)
    cfg, cell, done = cell_state(suite, variant, domain, seed, out=out, data_root=data_root, base_id=base_id,
                                 lrs=lrs)
    if done is not None:
        return {**done, "ran": False, "completed": True}  # made on these weights with this config
    twin = same_config_cell(out, cfg, domain, seed, base_id, skip=cell)
    if twin is not None:  # another row trains exactly this adapter here (e.g. inverted/shuffled of a uniform plan)
        rec = {**twin, "variant": variant.label, "method": variant.method, "tables": list(variant.tables),
               "seconds": 0.0, "same_as": twin.get("same_as", twin["variant"])}
        write_json(cell, rec)
        return {**rec, "ran": True, "completed": True}
    t0 = time.time()
    res = finetune(cfg, threads=threads, device=device, progress=progress)
    if not res.completed:
        return {"variant": variant.label, "domain": domain, "seed": seed, "ran": True, "completed": False,
                "steps": res.steps_done}
    ev = compact_eval(res.metrics["eval"])  # per-instance IoU + frame kept for the paired frame bootstrap
    rec = {"variant": variant.label, "method": variant.method, "domain": domain, "seed": seed, "base": base_id,
           "tables": list(variant.tables),
           "trainable": res.trainable, "steps": res.steps_done, "seconds": round(time.time() - t0, 2),
           "adapter": cfg.adapter.to_dict(), "config": cell_key(cfg), "eval": ev}
    write_json(cell, rec)
    keep_cell_adapter(suite, res.run_dir, out, cell.stem, seed)  # one seed's adapters, for "which blocks moved"
    if not keep_runs:
        shutil.rmtree(res.run_dir, ignore_errors=True)
    return {**rec, "ran": True, "completed": True}


STAGES = ("plans", "lr")
"""The stages before the cells, in order: each domain's CKA plans, then the learning-rate stage (`--stop-after`)."""


def stop_message(stage: str, out: Path) -> str:
    """What a run stopped by `--stop-after <stage>` says it left behind (no cell trained, no tables written)."""
    what = {"plans": f"each domain's CKA plans in {Path(out) / 'cka'}",
            "lr": f"the CKA plans and the learning-rate stage ({Path(out) / 'lr.json'})"}[stage]
    return f"stopped after the {stage} stage: {what}; no cell trained (run again without --stop-after to train them)"


def run_suite(suite: SuiteConfig, *, out: Path, data_root: Path | None = None, keep_runs: bool = False,
              threads: int | None = None, device: str | None = None, log=print,
              stop_after: str | None = None) -> dict[str, Any]:
    """Run every missing cell of `suite` in this process, one after another (resumable), then write the tables.

    The lr stage (`select_learning_rates`) runs first and the moved-blocks analysis last. Returns the tables'
    JSON. `stop_after` ("plans" or "lr", `STAGES`) ends the run after that stage and returns {} (no cell trains, no
    tables are written). `backend.jobs.suite_driver.run_suite_jobs` runs the same cells as jobs.
    """
    if stop_after is not None and stop_after not in STAGES:
        raise ConfigError(f"stop_after must be one of {STAGES}, not {stop_after!r}")
    from backend.study.stages import moved_blocks, select_learning_rates
    from backend.study.tables import write_tables

    out = Path(out)
    base_id = base_identity(suite)
    rows = write_suite_header(suite, out, base_id)
    if threads:
        import torch

        torch.set_num_threads(threads)
    for d in suite.domains:  # each domain's CKA plans on `device` first (cached in <out>/cka/)
        suite_plans(suite, d, out=out, data_root=data_root, base_id=base_id, device=device)
        if suite.cka_seeds:  # with independent CKA seeds, the target-vs-target floor beside them (a diagnostic)
            domain_target_floor(suite, d, domain_data(d, data_root), out, base_id=base_id, device=device)
    if stop_after == "plans":
        return {}
    lrs = select_learning_rates(suite, out=out, data_root=data_root, threads=threads, device=device)
    if stop_after == "lr":
        return {}
    todo = suite_cells(suite)
    t_start = time.time()
    for i, (v, d, s) in enumerate(todo):
        t0 = time.time()
        rec = run_cell(suite, v, d, s, out=out, data_root=data_root, base_id=base_id, threads=threads,
                       device=device, keep_runs=keep_runs, lrs=lrs)
        if not rec["ran"]:
            continue
        log(f"[{i + 1}/{len(todo)}] {v.label} / {d} / seed {s}: point mIoU "
            f"{rec['eval']['overall']['point']['miou']:.3f} ({time.time() - t0:.1f} s, {time.time() - t_start:.0f} s so far)")
    moved_blocks(suite, out=out, data_root=data_root, threads=threads, device=device, base=base_id)
    return write_tables(out, suite=suite, variants=rows, base=base_id)


def rewrite_tables(suite: SuiteConfig, out: Path) -> dict[str, Any]:
    """Rewrite `<out>/tables.json` and `tables.md` from the cells already there (nothing trains).

    Raises:
        ConfigError: `out` holds no suite.json (no suite ran there).
    """
    from backend.study.tables import write_tables

    out = Path(out)
    if not (out / "suite.json").exists():
        raise ConfigError(f"{out} holds no suite.json: run the suite there first (or point --out at its folder)")
    base_id = base_identity(suite)
    return write_tables(out, suite=suite, variants=suite_rows(suite), base=base_id)


def build_parser() -> argparse.ArgumentParser:
    """The suite command line (shared with `backend.jobs.suite_driver`, which runs --workers N)."""
    ap = argparse.ArgumentParser(prog="python -m backend.study", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", choices=sorted(SUITES) + ["paper"], default="study",
                    help="a named suite; 'paper' = the paper's design on the benchmarks found under --data-root")
    ap.add_argument("--pilot", type=Path, help="set the steps from this pilot.json's chosen budget")
    ap.add_argument("--data-root", type=Path, help="folder with one dataset per domain (paper: the six benchmarks)")
    ap.add_argument("--out", type=Path, help="results folder (default bench/results/experiments/<suite>)")
    ap.add_argument("--steps", type=int, help="override the suite's steps per cell (with --pilot: over its choice, "
                    "or the budget to run at when the pilot chose none; recorded as the suite's steps_source)")
    ap.add_argument("--seeds", help="comma-separated seeds overriding the suite's")
    ap.add_argument("--model", help="override the base model (registry name: sam-tiny, sam-vit-b/l/h)")
    ap.add_argument("--weights", help="override the base weights (embedded / random / HF folder / Meta .pth)")
    ap.add_argument("--batch-images", type=int, help="override the images per training step (paper: 8)")
    ap.add_argument("--cka-images", type=int, help="override the images per domain of the CKA (paper: 500)")
    ap.add_argument("--image-size", type=int, help="override the model input side in px (the study: 256; "
                    "default: the suite's)")
    ap.add_argument("--methods", help="comma list of baseline rows overriding the suite's (RepSAM rows always run)")
    ap.add_argument("--lr-grid", help="comma list of learning rates the lr stage tries per method on the validation "
                    "split (VeRA keeps its own range), or 'none' for no lr stage (every cell at the suite's lr)")
    ap.add_argument("--no-ablations", action="store_true", help="leave the ablation rows out")
    ap.add_argument("--allow-missing", action="store_true",
                    help="paper: run on the benchmarks found under --data-root when some of the six are absent")
    ap.add_argument("--keep-runs", action="store_true", help="keep each cell's run folder (adapters)")
    ap.add_argument("--threads", type=int, help="torch CPU threads per cell")
    ap.add_argument("--device", help="torch device of every cell (cpu, cuda); with Ray, cuda reserves 1 GPU per cell")
    ap.add_argument("--workers", type=int, default=0,
                    help="0: every cell in this process (default); N: cells as jobs on N local workers, or N at once "
                         "on Ray")
    ap.add_argument("--executor", choices=("local", "ray"), default="local", help="where cell jobs run (--workers >= 1)")
    ap.add_argument("--ray-address", help="Ray cluster address (with --executor ray; default: a local Ray)")
    ap.add_argument("--workspace", default="sessions",
                    help="job store of the cell jobs (default sessions: the studio's Jobs tab shows the suite)")
    ap.add_argument("--heartbeat-timeout", type=float, default=30.0,
                    help="seconds of worker silence after which its cell is re-queued")
    ap.add_argument("--tables-only", action="store_true",
                    help="rewrite tables.json / tables.md from the cells already in --out (trains nothing; safe "
                         "beside a running suite)")
    ap.add_argument("--stop-after", choices=STAGES,
                    help="stop after this stage (plans: each domain's CKA plans; lr: also the learning-rate stage) "
                         "and train no cell: e.g. review lr.json before the cells run")
    ap.add_argument("--dry-run", action="store_true",
                    help="list the cells and estimate CPU/GPU hours from a measured cell; runs nothing else")
    ap.add_argument("--json", type=Path, help="with --dry-run: also write the estimate as JSON here")
    return ap


def suite_from_args(a: argparse.Namespace) -> SuiteConfig:
    """The SuiteConfig the parsed command line names (a named suite or the paper's, with the overrides)."""
    if a.suite == "paper":
        from backend.study.paper_suite import paper_design

        suite = SuiteConfig(**paper_design(a.data_root, model=a.model, weights=a.weights,
                                           allow_missing=a.allow_missing))
    else:
        suite = SUITES[a.suite]
    over: dict[str, Any] = {}
    if a.steps:
        over["steps"] = a.steps
        over["steps_source"] = f"--steps {a.steps} on the command line"
    if a.seeds:
        over["seeds"] = tuple(int(s) for s in a.seeds.split(","))
    if a.batch_images:
        over["batch_images"] = a.batch_images
    if a.cka_images:
        over["cka_images"] = a.cka_images
    if a.image_size:
        over["image_size"] = a.image_size
    if a.methods:
        over["main_methods"] = tuple(m.strip() for m in a.methods.split(",") if m.strip())
    if a.no_ablations:
        over["ablations"] = False
    if getattr(a, "lr_grid", None):
        grid = () if a.lr_grid.strip().lower() == "none" else tuple(float(x) for x in a.lr_grid.split(",") if x.strip())
        over["lr_grid"] = grid
        if not grid:
            over["vera_lr_grid"] = ()
    if a.weights and a.suite != "paper":
        over["weights"] = a.weights
    if a.model and a.suite != "paper":
        over["model"] = a.model
    suite = replace(suite, **over) if over else suite
    if getattr(a, "pilot", None):
        from backend.study.stages import suite_from_pilot

        suite = suite_from_pilot(suite, a.pilot, steps=a.steps or None)
    return suite


def main(argv: list[str] | None = None) -> int:
    """CLI: run a suite in this process (default). --dry-run hands over to `python -m backend.study.estimate` and
    --workers N / --executor ray to `python -m backend.jobs.suite_driver` (the job queue is a layer above
    the study), with the same arguments."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = build_parser()
    a = ap.parse_args(argv)
    import subprocess

    if a.dry_run:  # the estimate measures a cell with the trainer: its own module and process
        return subprocess.call([sys.executable, "-m", "backend.study.estimate", *argv])
    if a.workers >= 1 or a.executor == "ray":
        return subprocess.call([sys.executable, "-m", "backend.jobs.suite_driver", *argv])
    try:
        suite = suite_from_args(a)
        out = a.out or Path("bench/results/experiments") / suite.name
        if a.tables_only:
            rewrite_tables(suite, out)
            print((out / "tables.md").read_text())
            return 0
        run_suite(suite, out=out, data_root=a.data_root, keep_runs=a.keep_runs, threads=a.threads, device=a.device,
                  stop_after=a.stop_after)
    except (ConfigError, DatasetError, JobError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if a.stop_after:
        print(stop_message(a.stop_after, out))
        return 0
    print((out / "tables.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

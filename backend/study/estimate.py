"""`--dry-run` of a suite: the list of its cells and an estimate of the device hours they take.

The estimate comes from a measurement, not a guess: one representative cell (RepSAM with depth on the suite's first
domain, the suite's model and weights) trains for a few real steps and evaluates a few frames on this machine's
device (or the one given). Per cell:

    seconds = setup + steps x step_s x (batch / measured batch) + eval_frames x eval_s_per_frame

(zero-shot cells train no step). Every trained method is charged RepSAM's step time: the adapters differ in
parameters, not in the encoder's forward/backward, which dominates (the `full` row is the exception and is
marked as a lower bound). On a CPU the step is measured at one image and scaled linearly to the suite's batch.
"""

from __future__ import annotations

import json
import math
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from backend.machine import machine_info
from backend.models.methods import get_method

__all__ = ["measure_cell", "estimate_suite", "format_estimate", "main"]


def measure_cell(suite, *, data_root: Path | None, device: str | None = None, threads: int | None = None,
                 steps: int = 3, eval_frames: int = 2, batch_images: int | None = None) -> dict[str, Any]:
    """Time a few real training steps and an evaluation of one representative cell of `suite`.

    Args:
        suite: the SuiteConfig; data_root: its datasets; device: torch device (None: cuda when available).
        steps: training steps timed (the first is a warm-up, left out of the mean when there are more).
        eval_frames: evaluation frames timed.
        batch_images: images per step during the measurement (None: the suite's on CUDA, 1 on a CPU).

    Returns:
        {"device", "setup_s", "step_s", "measured_batch", "eval_s_per_frame", "steps_timed", "frames_timed"}.
    """
    import torch

    from backend.models.adapters import module_shapes
    from backend.study.plans import plan_strategies, uniform_budget
    from backend.study.suite import cell_config, domain_data, rank_strategies, suite_rows
    from backend.training.model import build_base
    from backend.training.trainer import finetune

    if threads:
        torch.set_num_threads(threads)
    dev = device or ("cuda" if torch.cuda.is_available() else "cpu")
    rows = suite_rows(suite)
    v = next((r for r in rows if r.label == "repsam"), rows[-1])
    domain = suite.domains[0]
    data = domain_data(domain, data_root)
    shapes = module_shapes(build_base(suite.model, suite.weights, image_size=suite.image_size))
    uniform = {i: suite.budget_rank for i in range(len(shapes))}  # the plan's cost, without computing the CKA
    plans = {"plans": {s: uniform for s in plan_strategies(rank_strategies(rows))}, "shapes": shapes,
             "budget": uniform_budget(shapes, suite.budget_rank)}
    batch = batch_images or (suite.batch_images if dev.startswith("cuda") else 1)
    with tempfile.TemporaryDirectory(prefix="repsam-estimate-") as tmp:
        cfg, _ = cell_config(suite, v, domain, data, suite.seeds[0], plans, Path(tmp))
        cfg = replace(cfg, steps=steps, warmup=1, ckpt_every=steps, log_every=1, batch_images=batch,
                      max_val_frames=eval_frames, run_name="estimate")
        marks: list[tuple[str, int, float]] = []
        t0 = time.perf_counter()

        def progress(ev) -> bool:
            marks.append((ev.phase, ev.step, time.perf_counter()))
            return True

        res = finetune(cfg, progress=progress, device=dev)
        t_end = time.perf_counter()
    train = [t for ph, _, t in marks if ph == "train"]
    if not train:
        raise RuntimeError("the measured cell trained no step; cannot estimate a step time")
    per_step = [b - a for a, b in zip(train, train[1:])]
    step_s = sum(per_step) / len(per_step) if per_step else train[0] - t0
    setup_s = max(train[0] - t0 - step_s, 0.0)
    n_eval = sum(d.get("n_frames", d.get("frames", 0)) or 0 for d in res.metrics["eval"]["datasets"].values()) \
        or eval_frames
    eval_s = (t_end - train[-1]) / max(n_eval, 1)
    return {"device": dev, "setup_s": round(setup_s, 2), "step_s": round(step_s, 3), "measured_batch": batch,
            "eval_s_per_frame": round(eval_s, 3), "steps_timed": len(train), "frames_timed": n_eval,
            "cell": f"{v.label} / {domain} / seed {suite.seeds[0]}"}


def _done_cells(out: Path | None, base: str) -> set[tuple[str, str, int]]:
    if out is None or not (Path(out) / "cells").is_dir():
        return set()
    done = set()
    for p in (Path(out) / "cells").glob("*.json"):
        try:
            c = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if c.get("base") == base:
            done.add((c["variant"], c["domain"], int(c["seed"])))
    return done


def _eval_frames(suite, domain: str, data_root: Path | None) -> int:
    if suite.max_eval_frames is not None:
        return suite.max_eval_frames
    from backend.study.suite import domain_data
    from backend.training.data import load_frames

    return len(load_frames(domain_data(domain, data_root), split=suite.eval_split, max_frames=None))


def _lr_trials(suite, m: dict[str, Any], scale: float, data_root: Path | None, out: Path | None,
               base: str) -> list[dict[str, Any]]:
    """The lr stage's trials (one per method, rate and lr domain) with their estimated seconds; `done` when its
    JSON in <out>/lr/ was made on these weights (the CKA is not computed to check the rest of its key)."""
    if not suite.lr_grid:
        return []
    from backend.study.plans import split_size
    from backend.study.stages import lr_domains, lr_representatives, lr_trials
    from backend.study.suite import domain_data

    frames = {}
    for d in lr_domains(suite):
        n_val = split_size(domain_data(d, data_root), "val")
        frames[d] = n_val if suite.lr_val_frames is None else min(n_val, suite.lr_val_frames)
    trials = []
    for t in (t for method in lr_representatives(suite) for t in lr_trials(suite, method)):
        path = None if out is None else Path(out) / "lr" / f"{t.name}.json"
        try:
            done = path is not None and json.loads(path.read_text()).get("base") == base
        except (OSError, json.JSONDecodeError):
            done = False
        trials.append({"method": t.method, "domain": t.domain, "lr": t.lr, "seed": t.seed, "steps": suite.steps,
                       "val_frames": frames[t.domain],
                       "seconds": round(m["setup_s"] + suite.steps * m["step_s"] * scale
                                        + frames[t.domain] * m["eval_s_per_frame"], 1), "done": done})
    return trials


def estimate_suite(suite, *, data_root: Path | None = None, device: str | None = None, threads: int | None = None,
                   workers: int = 1, out: Path | None = None, measure: dict[str, Any] | None = None
                   ) -> dict[str, Any]:
    """The cells of `suite` and their estimated device time (from `measure_cell`, or `measure` when given).

    Returns:
        JSON-ready dict: machine, suite, measurement, cells [{variant, domain, seed, steps, seconds, done}],
        totals (cells, to_run, device_hours, wall_hours at `workers` cells at once).
    """
    from backend.study.suite import base_identity, suite_cells

    base = base_identity(suite)
    m = measure or measure_cell(suite, data_root=data_root, device=device, threads=threads)
    done = _done_cells(out, base)
    frames = {d: _eval_frames(suite, d, data_root) for d in suite.domains}
    scale = suite.batch_images / m["measured_batch"]
    cells = []
    for v, d, s in suite_cells(suite):
        steps = suite.steps if get_method(v.method).trains else 0
        sec = m["setup_s"] + steps * m["step_s"] * scale + frames[d] * m["eval_s_per_frame"]
        cells.append({"variant": v.label, "domain": d, "seed": s, "steps": steps, "eval_frames": frames[d],
                      "seconds": round(sec, 1), "done": (v.label, d, s) in done,
                      "lower_bound": get_method(v.method).all_weights})
    todo = [c for c in cells if not c["done"]]
    lr_trials = _lr_trials(suite, m, scale, data_root, out, base)
    lr_todo = [t for t in lr_trials if not t["done"]]
    dev_h = (sum(c["seconds"] for c in todo) + sum(t["seconds"] for t in lr_todo)) / 3600
    kind = "GPU" if m["device"].startswith("cuda") else "CPU"
    return {"machine": machine_info(),
            "suite": suite.name, "model": suite.model, "weights": suite.weights, "base": base,
            "measurement": m, "batch_scale": scale, "cells": cells, "lr_trials": lr_trials,
            "totals": {"cells": len(cells), "to_run": len(todo), "lr_trials": len(lr_trials),
                       "lr_trials_to_run": len(lr_todo),
                       "lr_hours": round(sum(t["seconds"] for t in lr_todo) / 3600, 3),
                       "device": m["device"], "kind": kind,
                       "device_hours": round(dev_h, 3), "workers": workers,
                       "wall_hours": round(dev_h / max(workers, 1), 3)}}


def format_estimate(est: dict[str, Any], *, max_rows: int = 40) -> str:
    """The estimate as a printable table (cells grouped by variant and domain)."""
    m, t = est["measurement"], est["totals"]
    lines = [f"suite {est['suite']}: {t['cells']} cells ({t['to_run']} to run) on {est['model']} "
             f"({est['weights']}), measured on {m['device']} ({est['machine']['host']}, {est['machine'].get('cpu', '?')})",
             f"measured cell {m['cell']}: setup {m['setup_s']} s, {m['step_s']} s/step at batch {m['measured_batch']}"
             + (f" (x{est['batch_scale']:g} for the suite's batch)" if est["batch_scale"] != 1 else "")
             + f", evaluation {m['eval_s_per_frame']} s/frame", "",
             "| variant | domain | seeds | steps | eval frames | s/cell | to run |", "|---|---|---|---|---|---|---|"]
    groups: dict[tuple[str, str], list[dict]] = {}
    for c in est["cells"]:
        groups.setdefault((c["variant"], c["domain"]), []).append(c)
    for i, ((v, d), cs) in enumerate(groups.items()):
        if i == max_rows:
            lines.append(f"| ... {len(groups) - max_rows} more rows | | | | | | |")
            break
        c = cs[0]
        lb = " (lower bound)" if c["lower_bound"] else ""
        lines.append(f"| {v} | {d} | {len(cs)} | {c['steps']} | {c['eval_frames']} | {c['seconds']:.0f}{lb} | "
                     f"{sum(not x['done'] for x in cs)} |")
    wall = t["wall_hours"]
    if t.get("lr_trials"):
        lines += ["", f"lr stage: {t['lr_trials']} trials on the validation split ({t['lr_trials_to_run']} to run), "
                      f"{t['lr_hours']:.2f} {t['kind']}-hours"]
    lines += ["", f"total: {t['device_hours']:.2f} {t['kind']}-hours for {t['to_run']} cells"
              + (f" and {t['lr_trials_to_run']} lr trials" if t.get("lr_trials") else "") + "; "
              f"{wall:.2f} h wall-clock at {t['workers']} cell(s) at once"
              + ("" if math.isfinite(wall) else "")]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """CLI (the arguments of `python -m backend.study ... --dry-run`): print, optionally write JSON."""
    import sys

    from backend.data.imageio import write_json
    from backend.errors import ConfigError, DatasetError
    from backend.study.experiments import build_parser, suite_from_args

    argv = list(sys.argv[1:] if argv is None else argv)
    a = build_parser().parse_args(argv)
    try:
        suite = suite_from_args(a)
        out = a.out or Path("bench/results/experiments") / suite.name
        est = estimate_suite(suite, data_root=a.data_root, device=a.device, threads=a.threads,
                             workers=max(a.workers, 1), out=out)
    except (ConfigError, DatasetError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(format_estimate(est))
    if a.json:
        write_json(a.json, {**est, "command": "python -m backend.study " + " ".join(argv)})
        print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

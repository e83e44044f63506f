"""Grasping evaluation throughput: trials per minute per worker and where the time goes.

For each scenario, `--trials` trials are prepared (scene build + settle + first render, shared by the models)
and run with the reference rows (oracle, box-only) on one process; the time of every (model, trial) is split
into rendering, segmentation, planning and physics (world build, settling, motion, lift and hold).
Prints a table and writes bench/results/bench_grasping.json.

    .venv/bin/python bench/bench_grasping.py --trials 2 --scenarios standard,transparent,clutter,bin
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("OMP_NUM_THREADS", "1")

from bench._common import machine_info, table, write_result  # noqa: E402
from backend.grasping.config import SCENARIOS, TrialConfig  # noqa: E402
from backend.grasping.segmenters import make_segmenter  # noqa: E402
from backend.grasping.trial import prepare_trial, run_trial  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--trials", type=int, default=2, help="trials per scenario")
    ap.add_argument("--seed", type=int, default=42)
    ap.add_argument("--models", default="oracle,box-only")
    ap.add_argument("--robot", default="panda", choices=("panda", "floating"))
    ap.add_argument("--size", default="640x480")
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    cfg = TrialConfig(robot=args.robot, image_width=w, image_height=h)
    models = [m.strip() for m in args.models.split(",") if m.strip()]
    segs = {m: make_segmenter(m) for m in models}
    rows, per_trial = [], []
    for sc in [s.strip() for s in args.scenarios.split(",") if s.strip()]:
        acc = {"render_s": 0.0, "segmentation_s": 0.0, "planning_s": 0.0, "physics_s": 0.0}
        n = succ = 0
        t_start = time.perf_counter()
        for t in range(args.trials):
            prep = prepare_trial(sc, args.seed, t, cfg)
            share = 1.0 / len(models)  # the prepared first view is shared by every model of the trial
            acc["render_s"] += prep.timings["render_s"]
            acc["physics_s"] += prep.timings["physics_s"]
            for m in models:
                r = run_trial(prep, segs[m], model=m)
                acc["render_s"] += r.render_s
                acc["segmentation_s"] += r.segmentation_s
                acc["planning_s"] += r.planning_s
                acc["physics_s"] += r.execution_s
                n += 1
                succ += int(r.success)
                per_trial.append({"scenario": sc, "trial": t, "model": m, "success": r.success, "failure": r.failure,
                                  "regrasps": r.regrasps, "steps": r.steps, "target": r.target.get("family"),
                                  "render_s": round(r.render_s + share * prep.timings["render_s"], 3),
                                  "segmentation_s": round(r.segmentation_s, 3), "planning_s": round(r.planning_s, 3),
                                  "physics_s": round(r.execution_s + share * prep.timings["physics_s"], 3)})
        wall = time.perf_counter() - t_start
        total = sum(acc.values())
        rows.append({"scenario": sc, "runs": n, "success": succ / max(n, 1), "s_per_trial": wall / max(n, 1),
                     "trials_per_min_per_worker": 60.0 * n / wall,
                     **{f"{k[:-2]}_%": 100.0 * v / max(total, 1e-9) for k, v in acc.items()},
                     **{f"{k[:-2]}_s_per_trial": v / max(n, 1) for k, v in acc.items()}})
    cols = ["scenario", "runs", "success", "s_per_trial", "trials_per_min_per_worker", "render_%", "segmentation_%",
            "planning_%", "physics_%"]
    print(table(rows, cols))
    path = write_result("bench_grasping", {
        "machine": machine_info(note="2 shared cores; a model was pretraining in the background"),
        "settings": {"robot": args.robot, "size": args.size, "models": models, "trials": args.trials,
                     "seed": args.seed, "trial_config": cfg.to_dict()},
        "rows": rows, "per_trial": per_trial,
    })
    print(f"wrote {path}")


if __name__ == "__main__":
    main()

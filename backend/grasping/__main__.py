"""Command line of the grasping evaluation.

    python -m backend.grasping --models oracle,box-only,sam-tiny,runs/lora --scenario transparent \
        --seeds 42,123 --trials 25 --workers 2 --out bench/results/grasping/
    python -m backend.grasping ... --executor ray --ray-address auto    # one job per (model, seed) on Ray

`--scenario all` (or a comma list) runs each scenario into `<out>/<scenario>/` and writes a combined
`<out>/grasping.md`; a single scenario writes straight into `<out>`. Interrupted runs resume.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from backend.errors import RepSAMError
from backend.grasping.config import ROBOTS, SCENARIOS, GraspEvalConfig, TrialConfig
from backend.atomic import atomic_write_text


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m backend.grasping", description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", default="oracle,box-only,sam-tiny",
                    help="comma list: oracle, box-only, model names or checkpoint / run paths (first non-reference "
                         "model = zero-shot baseline)")
    ap.add_argument("--scenario", default="standard", help=f"one of {', '.join(SCENARIOS)}, a comma list, or 'all'")
    ap.add_argument("--seeds", default="42,123,456,789,1024", help="comma list of scene seeds")
    ap.add_argument("--trials", type=int, default=25, help="trials per seed")
    ap.add_argument("--workers", type=int, default=1,
                    help="parallel worker processes (with --executor: queue workers, or shards at once on Ray)")
    ap.add_argument("--executor", choices=("pool", "local", "ray"), default="pool",
                    help="pool: a process pool in this run (default); local / ray: one job per (model, seed) on the "
                         "job queue, served by local worker processes or a Ray cluster")
    ap.add_argument("--ray-address", help="Ray cluster address (with --executor ray; default: a local Ray)")
    ap.add_argument("--workspace", default="sessions", help="job store of the shard jobs (with --executor)")
    ap.add_argument("--out", default="bench/results/grasping", help="results folder")
    ap.add_argument("--robot", choices=ROBOTS, default="panda", help="panda arm, or the floating hand (faster)")
    ap.add_argument("--size", default="640x480", help="rendered image WIDTHxHEIGHT")
    ap.add_argument("--ideal-sensor", action="store_true", help="no sensor noise / transparent-depth corruption")
    ap.add_argument("--device", default="cpu", help="torch device of the models")
    ap.add_argument("--no-bar", action="store_true", help="no progress bar")
    ap.add_argument("--dry-run", action="store_true",
                    help="list the (scenario, model, seed) shards and estimate device hours from one measured trial")
    ap.add_argument("--json", help="with --dry-run: also write the estimate as JSON here")
    args = ap.parse_args(argv)

    from backend.grasping.runner import run_evaluation

    scenarios = list(SCENARIOS) if args.scenario == "all" else [s.strip() for s in args.scenario.split(",") if s.strip()]
    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        print(f"error: --size must look like 640x480, got {args.size!r}", file=sys.stderr)
        return 2
    try:
        trial = TrialConfig(robot=args.robot, image_width=w, image_height=h, sensor_noise=not args.ideal_sensor)
        if args.dry_run:
            from backend.grasping.estimate import estimate_evaluation, format_grasp_estimate

            cfgs = [GraspEvalConfig(models=args.models, scenario=sc, seeds=args.seeds, trials=args.trials,
                                    out=args.out, workers=args.workers, trial=trial) for sc in scenarios]
            est = estimate_evaluation(cfgs, device=args.device, workers=args.workers)
            print(format_grasp_estimate(est))
            if args.json:
                atomic_write_text(Path(args.json), json.dumps(
                    {**est, "command": "python -m backend.grasping " + " ".join(argv if argv is not None else
                                                                                  sys.argv[1:])}, indent=1))
                print(f"wrote {args.json}")
            return 0
        evaluations = [(GraspEvalConfig(models=args.models, scenario=sc, seeds=args.seeds, trials=args.trials,
                                        out=args.out, workers=args.workers, trial=trial),
                        Path(args.out) if len(scenarios) == 1 else Path(args.out) / sc) for sc in scenarios]
        if args.executor == "pool":  # one scenario after another, each table printed as it is done
            reports = (run_evaluation(cfg, out_dir=out, show_bar=not args.no_bar, device=args.device)
                       for cfg, out in evaluations)
        else:  # every scenario's (model, seed) shards on the queue at once
            from backend.grasping.sharded import run_sharded_many

            reports = run_sharded_many(evaluations, executor=args.executor, workers=args.workers,
                                       workspace=args.workspace, ray_address=args.ray_address, device=args.device)
        tables = []
        for (_, out), report in zip(evaluations, reports):
            md = report.markdown()
            tables.append(md)
            print(md)
            print(f"wrote {out / 'grasping.json'} and {out / 'grasping.md'}")
        if len(scenarios) > 1:
            from backend.grasping.family import family_markdown, write_family

            fam = write_family(args.out)
            tables.append(family_markdown(json.loads(fam.read_text())))
            print(tables[-1])
            atomic_write_text(Path(args.out) / "grasping.md", "\n".join(tables))
    except RepSAMError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

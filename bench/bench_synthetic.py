"""Benchmark: synthetic RGB-D frames per second per domain (render + write to disk), default 640x480.

    python bench/bench_synthetic.py [--n 8] [--width 640] [--height 480] [--workers 1] [--parallel 2]

For each domain, `generate()` writes `n` frames into a temporary folder; the table reports frames/s of the
whole pipeline (scene building, raycasting, sensor model, PNG encoding, atomic writes) and of rendering alone
(`render_unit`, no disk). Because the machine may be shared, wall-clock is noisy: every row also gives the CPU
seconds per frame (`time.process_time` of this process, all its threads) of the pipeline and of rendering alone,
and `cpu_bound_fps` = 1 / those CPU seconds, what one worker reaches on an idle core. With `--parallel P` (> 1)
`generate(..., workers=P)` runs too (wall-clock frames/s and the CPU seconds of its worker processes; worker
start-up, i.e. imports, is included, and a domain with a single unit of frames runs in one process).
Writes bench/results/bench_synthetic.json with the machine, the command, the load average and the numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from backend.data.synthetic import ALL_DOMAINS, GENERATOR_VERSION, domain_config, generate  # noqa: E402
from backend.data.synthetic.generate import render_unit  # noqa: E402

TARGET_FPS = 3.0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--n", type=int, default=8, help="frames per domain")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--parallel", type=int, default=2, help="also run generate() with this many workers (0/1: skip)")
    p.add_argument("--domains", nargs="*", default=list(ALL_DOMAINS))
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "bench_synthetic.json")
    args = p.parse_args(argv)
    render_unit("clutter", 0, 1, seed=123, width=args.width, height=args.height)  # warm imports and caches
    rows = []
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        for d in args.domains:
            t0 = time.perf_counter()
            c0 = time.process_time()
            generate(d, args.n, Path(tmp) / d, seed=0, width=args.width, height=args.height, workers=args.workers)
            wall = time.perf_counter() - t0
            cpu = time.process_time() - c0
            per = 1 if d == "natural" else domain_config(d).frames_per_scene
            t1 = time.perf_counter()
            c1 = time.process_time()
            k = 0
            for u in range(max(1, min(3, args.n // per))):
                frames, _ = render_unit(d, u, min(per, args.n), seed=0, width=args.width, height=args.height)
                k += len(frames)
            render_wall = (time.perf_counter() - t1) / k
            render_cpu = (time.process_time() - c1) / k
            row = {"domain": d, "frames": args.n, "seconds": round(wall, 3), "fps": round(args.n / wall, 2),
                   "cpu_seconds_per_frame": round(cpu / args.n, 3), "cpu_bound_fps": round(args.n / cpu, 2),
                   "render_only_fps": round(1 / render_wall, 2),
                   "render_only_cpu_seconds_per_frame": round(render_cpu, 3),
                   "meets_target": args.n / wall >= TARGET_FPS}
            if args.parallel > 1:
                ch0 = resource.getrusage(resource.RUSAGE_CHILDREN)
                t2 = time.perf_counter()
                generate(d, args.n, Path(tmp) / f"{d}-par", seed=0, width=args.width, height=args.height,
                         workers=args.parallel)
                par_wall = time.perf_counter() - t2
                ch1 = resource.getrusage(resource.RUSAGE_CHILDREN)
                child_cpu = (ch1.ru_utime - ch0.ru_utime) + (ch1.ru_stime - ch0.ru_stime)
                row.update({f"fps_workers_{args.parallel}": round(args.n / par_wall, 2),
                            f"worker_cpu_seconds_per_frame_{args.parallel}": round(child_cpu / args.n, 3),
                            f"meets_target_workers_{args.parallel}": args.n / par_wall >= TARGET_FPS})
            rows.append(row)
            r = rows[-1]
            par = f", {r[f'fps_workers_{args.parallel}']:.2f}/s with {args.parallel} workers" if args.parallel > 1 else ""
            print(f"{d:>12}  {r['fps']:6.2f} frames/s  {r['cpu_seconds_per_frame']:.3f} CPU s/frame  (render only "
                  f"{r['render_only_fps']:6.2f}/s, {r['render_only_cpu_seconds_per_frame']:.3f} CPU s/frame{par})", flush=True)
    result = {
        "benchmark": "bench_synthetic",
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "generator_version": GENERATOR_VERSION,
        "resolution": [args.width, args.height],
        "workers": args.workers,
        "parallel_workers": args.parallel if args.parallel > 1 else None,
        "target_fps": TARGET_FPS,
        "machine": {"platform": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count(),
                    "processor": platform.processor() or platform.machine(),
                    "loadavg_before": [round(x, 2) for x in load_before],
                    "loadavg_after": [round(x, 2) for x in os.getloadavg()]},
        "results": rows,
        "mean_fps": round(sum(r["fps"] for r in rows) / len(rows), 2),
        "mean_cpu_seconds_per_frame": round(sum(r["cpu_seconds_per_frame"] for r in rows) / len(rows), 3),
        "mean_cpu_bound_fps": round(sum(r["cpu_bound_fps"] for r in rows) / len(rows), 2),
    }
    if args.parallel > 1:
        result[f"mean_fps_workers_{args.parallel}"] = round(
            sum(r[f"fps_workers_{args.parallel}"] for r in rows) / len(rows), 2)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp_path = args.out.with_suffix(".json.tmp")
    tmp_path.write_text(json.dumps(result, indent=1) + "\n")
    tmp_path.replace(args.out)
    print(f"\n{'domain':>12}  {'frames/s':>8}  {'CPU s/frame':>11}  {'cpu-bound/s':>11}  {'render-only':>11}  {'target':>6}"
          + (f"  {f'{args.parallel} workers':>10}" if args.parallel > 1 else ""))
    for r in rows:
        line = (f"{r['domain']:>12}  {r['fps']:8.2f}  {r['cpu_seconds_per_frame']:11.3f}  {r['cpu_bound_fps']:11.2f}  "
                f"{r['render_only_fps']:11.2f}  {'ok' if r['meets_target'] else 'MISS':>6}")
        if args.parallel > 1:
            line += f"  {r[f'fps_workers_{args.parallel}']:10.2f}"
        print(line)
    print(f"load average before/after: {result['machine']['loadavg_before']} / {result['machine']['loadavg_after']}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

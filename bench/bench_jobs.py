"""Benchmark of the job queue: submit-to-running latency, throughput with several workers, exactly-once proof.

    .venv/bin/python bench/bench_jobs.py [--jobs 200] [--workers 2] [--latency-samples 10]

Runs real worker processes (local executor: one child process per job) on a temporary workspace with the
`sleep` diagnostic kind. Each sleep run appends a line to its job's `checkpoint/runs.log`, so the proof
that no job was lost or run twice does not rely on the store alone. Prints a table and writes
bench/results/bench_jobs.json (machine, command, numbers).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sqlite3
import statistics
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from backend.jobs import JobQueue, JobState, start_worker_process  # noqa: E402
from backend.jobs.context import job_dirs  # noqa: E402


def _machine() -> dict:
    return {"platform": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count(),
            "sqlite": sqlite3.sqlite_version, "load_avg_1m_at_start": os.getloadavg()[0],
            "processor": platform.processor() or platform.machine()}


def _latency(queue: JobQueue, samples: int) -> dict:
    """Submit one job at a time to an idle worker; time the claim and the job's first own report."""
    claimed, reported = [], []
    for _ in range(samples):
        t0 = time.time()
        job_id = queue.submit("sleep", {"seconds": 0.0, "steps": 1})
        first_claim = first_report = None
        while first_report is None:
            status = queue.status(job_id)
            now = time.time()
            if first_claim is None and status.started is not None:
                first_claim = status.started - t0
            if status.message.startswith("step ") or status.done:
                first_report = now - t0
            time.sleep(0.002)
        queue.wait(job_id, timeout=60)
        claimed.append(first_claim)
        reported.append(first_report)
        time.sleep(0.2)  # let the worker go idle again
    return {
        "samples": samples,
        "submit_to_claimed_ms": {"median": 1e3 * statistics.median(claimed), "max": 1e3 * max(claimed)},
        "submit_to_first_progress_ms": {"median": 1e3 * statistics.median(reported), "max": 1e3 * max(reported)},
    }


def _throughput(queue: JobQueue, workspace: Path, n_jobs: int) -> dict:
    t0 = time.monotonic()
    ids = [queue.submit("sleep", {"seconds": 0.0, "steps": 1}) for _ in range(n_jobs)]
    submit_s = time.monotonic() - t0
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline:
        pending = queue.list(states=[JobState.QUEUED, JobState.RUNNING])
        if not pending:
            break
        time.sleep(0.05)
    wall = time.monotonic() - t0
    finals = [queue.status(j) for j in ids]
    runs = [len((job_dirs(workspace, j)[1] / "runs.log").read_text().splitlines())
            if (job_dirs(workspace, j)[1] / "runs.log").exists() else 0 for j in ids]
    states = Counter(s.state.value for s in finals)
    return {
        "jobs": n_jobs, "submit_s": submit_s, "wall_s": wall, "jobs_per_s": n_jobs / wall,
        "states": dict(states), "lost": sum(r == 0 for r in runs), "run_twice": sum(r > 1 for r in runs),
        "max_attempts_seen": max(s.attempts for s in finals),
        "jobs_per_worker": dict(Counter(s.worker for s in finals)),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=200)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--latency-samples", type=int, default=10)
    parser.add_argument("--poll-interval", type=float, default=0.1, help="worker poll interval (s)")
    parser.add_argument("--out", default=str(ROOT / "bench" / "results" / "bench_jobs.json"))
    args = parser.parse_args(argv)

    machine = _machine()
    with tempfile.TemporaryDirectory(prefix="bench_jobs_") as tmp:
        workspace = Path(tmp) / "ws"
        with JobQueue(workspace) as queue:
            first = start_worker_process(workspace, poll_interval=args.poll_interval)
            latency = _latency(queue, args.latency_samples)
            workers = [first] + [start_worker_process(workspace, poll_interval=args.poll_interval)
                                 for _ in range(args.workers - 1)]
            throughput = _throughput(queue, workspace, args.jobs)
            for w in workers:
                w.stop()

    result = {
        "benchmark": "bench_jobs", "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "machine": machine,
        "settings": {"workers": args.workers, "concurrency_per_worker": 1, "poll_interval_s": args.poll_interval,
                     "executor": "local (one child process per job)", "job": "sleep seconds=0 steps=1"},
        "latency": latency, "throughput": throughput,
        "exactly_once": throughput["lost"] == 0 and throughput["run_twice"] == 0
        and throughput["states"] == {"succeeded": args.jobs},
    }
    rows = [
        ("submit -> claimed (median / max)",
         f"{latency['submit_to_claimed_ms']['median']:.0f} / {latency['submit_to_claimed_ms']['max']:.0f} ms"),
        ("submit -> first progress of the job process",
         f"{latency['submit_to_first_progress_ms']['median']:.0f} / "
         f"{latency['submit_to_first_progress_ms']['max']:.0f} ms"),
        (f"throughput, {args.jobs} trivial jobs, {args.workers} workers",
         f"{throughput['jobs_per_s']:.1f} jobs/s ({throughput['wall_s']:.1f} s)"),
        ("states", json.dumps(throughput["states"])),
        ("lost / run twice", f"{throughput['lost']} / {throughput['run_twice']}"),
        ("jobs per worker", ", ".join(str(v) for v in throughput["jobs_per_worker"].values())),
    ]
    width = max(len(k) for k, _ in rows)
    print(f"bench_jobs on {machine['cpus']} CPUs ({machine['platform']}), load {machine['load_avg_1m_at_start']:.2f}")
    for key, value in rows:
        print(f"  {key:<{width}}  {value}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = out.with_name(f".{out.name}.tmp")
    tmp_out.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp_out, out)
    print(f"wrote {out}")
    return 0 if result["exactly_once"] else 1


if __name__ == "__main__":
    sys.exit(main())

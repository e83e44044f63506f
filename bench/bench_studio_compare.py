"""The studio's cached click, this checkout against an earlier commit, measured back to back on one machine.

    git worktree add --detach /tmp/before <commit>          # the code to compare against (its own checkout)
    .venv/bin/python bench/bench_studio_compare.py --before /tmp/before --rounds 2

Each round runs `bench/bench_studio.py` in the earlier checkout, then in this one (the same script each
checkout ships, the same machine, one after the other), and keeps each run's cached-click and first-click
medians. Rounds alternate so that a change in the machine's load shows as a spread between rounds rather than as a
difference between the two commits. Writes bench/results/bench_studio_compare.json (the ratio this / before per
round and over the rounds' medians) and prints a table. Issue 38's goal: cached click p50 <= 0.75x.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench._common import cpu_name, machine_info, table, write_result  # noqa: E402

GOAL = 0.75


def commit_of(tree: Path) -> str:
    """The commit checked out in `tree` (short hash; '+dirty' when tracked files outside bench/results/ have
    uncommitted changes: the benches rewrite their own JSON there)."""
    head = subprocess.run(["git", "-C", str(tree), "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                          check=True).stdout.strip()
    dirty = subprocess.run(["git", "-C", str(tree), "diff", "--quiet", "HEAD", "--", ".",
                            ":(exclude)bench/results"], check=False).returncode != 0
    return head + ("+dirty" if dirty else "")


def run_bench(tree: Path, python: str, timeout: float) -> dict[str, Any]:
    """Run `tree`'s bench/bench_studio.py and return the JSON it wrote there."""
    proc = subprocess.run([python, "bench/bench_studio.py"], cwd=tree, capture_output=True, text=True,
                          timeout=timeout, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"bench_studio.py failed in {tree} (exit {proc.returncode}):\n{proc.stderr[-2000:]}")
    return json.loads((tree / "bench" / "results" / "bench_studio.json").read_text())


def summary(res: dict[str, Any]) -> dict[str, float]:
    return {"cached_click_p50_ms": res["cached_click"]["p50_ms"], "cached_click_p95_ms": res["cached_click"]["p95_ms"],
            "first_click_p50_ms": res["first_click_new_frame"]["p50_ms"],
            "load_before": res["machine"].get("load_avg_before", res["machine"].get("load_avg", [None]))[0]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=Path, required=True, help="a checkout (git worktree) of the earlier commit")
    ap.add_argument("--rounds", type=int, default=2, help="before/after pairs, run alternately")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds one bench_studio.py run may take")
    args = ap.parse_args(argv)
    before = args.before.resolve()
    if not (before / "bench" / "bench_studio.py").exists():
        raise SystemExit(f"{before} has no bench/bench_studio.py: give a checkout of the project (git worktree add)")
    trees = {"before": before, "this": ROOT}
    commits = {k: commit_of(t) for k, t in trees.items()}
    rounds = []
    for i in range(args.rounds):
        got = {k: summary(run_bench(t, sys.executable, args.timeout)) for k, t in trees.items()}
        got["ratio_cached_p50"] = got["this"]["cached_click_p50_ms"] / got["before"]["cached_click_p50_ms"]
        rounds.append(got)
        print(f"round {i + 1}: before {got['before']['cached_click_p50_ms']:.0f} ms, this "
              f"{got['this']['cached_click_p50_ms']:.0f} ms ({got['ratio_cached_p50']:.2f}x)", flush=True)
    med = {k: statistics.median(r[k]["cached_click_p50_ms"] for r in rounds) for k in trees}
    ratio = med["this"] / med["before"]
    res = {"command": "python bench/bench_studio_compare.py " + " ".join(argv or sys.argv[1:]),
           "machine": machine_info(), "cpu": cpu_name(), "commits": commits, "rounds": rounds,
           "median_cached_click_p50_ms": med, "ratio_cached_p50": ratio, "goal": GOAL, "met": ratio <= GOAL}
    rows = [{"round": i + 1, "before ms": r["before"]["cached_click_p50_ms"], "this ms": r["this"]["cached_click_p50_ms"],
             "this / before": r["ratio_cached_p50"]} for i, r in enumerate(rounds)]
    print(table(rows, ["round", "before ms", "this ms", "this / before"]))
    print(f"median over rounds: {ratio:.2f}x ({commits['this']} vs {commits['before']}); goal <= {GOAL}x: "
          f"{'met' if ratio <= GOAL else 'not met'}")
    print(f"wrote {write_result('bench_studio_compare', res)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

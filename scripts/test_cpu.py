"""Sum the CPU seconds `pytest --cpu-report DIR` recorded: the top tests and files by CPU, and the totals.

Usage: python scripts/test_cpu.py DIR [--top 30]

CPU, not wall time, is what a 2-core `make test` runs out of: when the tests together need C CPU-seconds, two cores
cannot finish them in less than C / 2 seconds. A test's children are the processes it started and waited for (job
workers, CLIs, Chromium); a process it left running is counted by whoever reaps it.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path


def load(folder: Path) -> list[dict]:
    """Every recorded test of DIR/cpu-*.jsonl (one dict per test: test, self_s, children_s, wall_s, worker)."""
    rows = []
    for path in sorted(Path(folder).glob("cpu-*.jsonl")):
        rows += [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    if not rows:
        raise SystemExit(f"no cpu-*.jsonl in {folder}: run pytest with --cpu-report {folder} first")
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--top", type=int, default=30)
    a = ap.parse_args(argv)
    rows = load(a.folder)
    for r in rows:
        r["cpu_s"] = r["self_s"] + r["children_s"]
    total, kids = sum(r["cpu_s"] for r in rows), sum(r["children_s"] for r in rows)
    print(f"{len(rows)} tests, {total / 60:.1f} CPU-min ({kids / 60:.1f} of it in child processes), "
          f"{sum(r['wall_s'] for r in rows) / 60:.1f} min of test wall time summed over workers")
    print(f"\ntop {a.top} tests by CPU s (self + children, wall):")
    for r in sorted(rows, key=lambda r: -r["cpu_s"])[:a.top]:
        print(f"{r['cpu_s']:8.1f} {r['children_s']:7.1f} {r['wall_s']:7.1f}  {r['test']}")
    files: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0, 0])
    for r in rows:
        f = files[r["test"].split("::")[0]]
        f[0] += r["cpu_s"]
        f[1] += r["children_s"]
        f[2] += 1
    print(f"\ntop {a.top} files by CPU s (children, tests):")
    for name, (c, k, n) in sorted(files.items(), key=lambda kv: -kv[1][0])[:a.top]:
        print(f"{c:8.1f} {k:7.1f} {n:5d}  {name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

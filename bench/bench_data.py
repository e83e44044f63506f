"""Benchmark: load one 640x480 OCID-layout frame and build its point cloud (target: < 30 ms).

Writes a full-size OCID fixture into a temp dir, then times (median / p95 over repeats):
  - load_cold: open the dataset and read frame 0, including the one-off intrinsics fit to the sequence's .pcd
  - load: read a frame (intrinsics cached per sequence)
  - point_cloud: back-project a frame's valid depth pixels
  - load+point_cloud: the two together, what a click in the studio pays for a new frame
Prints a table and writes bench/results/bench_data.json.

Usage: .venv/bin/python bench/bench_data.py [--repeats 30]
"""

from __future__ import annotations

import argparse
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from backend.data import open_dataset  # noqa: E402
from backend.data.imageio import write_json  # noqa: E402
from backend.data.pointcloud import point_cloud  # noqa: E402
from tests.fixtures.datasets import make_ocid  # noqa: E402


def _stats(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms)
    return {"median_ms": float(np.median(a)), "p95_ms": float(np.percentile(a, 95)), "n": int(a.size)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "bench_data.json")
    args = ap.parse_args()
    times: dict[str, list[float]] = {"load_cold": [], "load": [], "point_cloud": [], "load+point_cloud": []}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "OCID-dataset"
        make_ocid(root, sequences=("ARID20/floor/bottom/seq01",), frames_per_seq=4, width=640, height=480,
                  noise=20.0)  # sensor-like texture: files compress like real OCID captures
        n_points = 0
        for r in range(args.repeats):
            t0 = time.perf_counter()
            ds = open_dataset(root, fmt="ocid")
            ds[0]
            times["load_cold"].append((time.perf_counter() - t0) * 1e3)
            i = 1 + r % (len(ds) - 1)
            t0 = time.perf_counter()
            frame = ds[i]
            t1 = time.perf_counter()
            pts, _, _ = point_cloud(frame)
            t2 = time.perf_counter()
            times["load"].append((t1 - t0) * 1e3)
            times["point_cloud"].append((t2 - t1) * 1e3)
            times["load+point_cloud"].append((t2 - t0) * 1e3)
            n_points = len(pts)
    results = {k: _stats(v) for k, v in times.items()}
    report = {
        "benchmark": "bench_data",
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpu_count": __import__("os").cpu_count(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "opencv": __import__("cv2").__version__,
            "load_average_1min": __import__("os").getloadavg()[0],  # the machine is shared: context for the numbers
        },
        "frame": {"format": "ocid", "width": 640, "height": 480, "points": n_points},
        "target_ms": {"load+point_cloud": 30.0},
        "results": results,
        "meets_target": results["load+point_cloud"]["median_ms"] < 30.0,
    }
    print(f"{'step':<18}{'median ms':>11}{'p95 ms':>10}")
    for k, v in results.items():
        print(f"{k:<18}{v['median_ms']:>11.2f}{v['p95_ms']:>10.2f}")
    print(f"points per frame: {n_points}; target load+point_cloud < 30 ms: {'met' if report['meets_target'] else 'NOT met'}")
    write_json(args.out, report)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

"""Benchmark: reading a 1280x720 robot recording vs reading the same frames from the `repsam` layout.

Renders a few 1280x720 frames of a synthetic scene seen by a colour camera and a depth camera 25 mm apart
(tests/fixtures/recordings.py), writes them (cycled to --frames pairs at 30 Hz) as a ROS 1 bag, a ROS 2 sqlite3
bag and a ROS 2 MCAP bag (rgb8 colour, 16UC1 depth, CameraInfo, /tf_static), plus an already-aligned variant and
a compressed one (jpeg colour, compressedDepth png), extracts one into the repsam layout, and times per source:
  - open_ms: open the dataset (index, stream discovery, pairing); nothing but first messages decoded
  - first_frame_ms: open + dataset[0] (what the studio waits for before the first point cloud)
  - fps: frames per second over every frame (decode + registration for a bag; PNG decode for repsam)
and the ratios of each to the repsam layout measured in the same run. Prints a table and writes
bench/results/bench_recording.json.

Usage: .venv/bin/python bench/bench_recording.py [--frames 30] [--repeats 3]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from bench._common import machine_info, table, write_result  # noqa: E402
from backend.data import open_dataset  # noqa: E402
from backend.data.recording.extract import extract  # noqa: E402
from backend.data.recording.writer import write_recording  # noqa: E402
from tests.fixtures.recordings import T_COLOUR_DEPTH, aligned_recording, render_rig, stamps  # noqa: E402

W, H = 1280, 720


def _time_source(path: Path, repeats: int) -> dict[str, float]:
    opens, firsts, fps = [], [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        ds = open_dataset(path)
        t1 = time.perf_counter()
        ds[0]
        t2 = time.perf_counter()
        for i in range(len(ds)):
            ds[i]
        t3 = time.perf_counter()
        opens.append((t1 - t0) * 1e3)
        firsts.append((t2 - t0) * 1e3)
        fps.append(len(ds) / (t3 - t2))
        if hasattr(ds, "close"):
            ds.close()
    return {"open_ms": float(np.median(opens)), "first_frame_ms": float(np.median(firsts)),
            "fps": float(np.median(fps)), "frames": len(ds)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=30, help="colour/depth pairs per recording")
    ap.add_argument("--distinct", type=int, default=3, help="distinct rendered frames (cycled)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    rig = render_rig(args.distinct, width=W, height=H)
    t = stamps(args.frames)
    colour = [(ti, rig.colour[i % args.distinct].rgb) for i, ti in enumerate(t)]
    depth = [(ti + 2_000_000, rig.depth[i % args.distinct].depth) for i, ti in enumerate(t)]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        sources = {}
        for kind, name in (("ros1", "rec.bag"), ("ros2", "rec_db3"), ("mcap", "rec_mcap")):
            sources[f"{kind} rgb8+16UC1, registered"] = write_recording(
                tmp / name, colour, depth, colour_k=rig.colour_k, depth_k=rig.depth_k, kind=kind,
                T_colour_depth=T_COLOUR_DEPTH)
        sources["ros1 rgb8+16UC1, aligned"] = aligned_recording(tmp / "aligned.bag", _cycled(rig, args), kind="ros1",
                                                                times=t)
        sources["mcap jpeg+compressedDepth, registered"] = write_recording(
            tmp / "compressed_mcap", colour, depth, colour_k=rig.colour_k, depth_k=rig.depth_k, kind="mcap",
            colour_encoding="jpeg", depth_encoding="compressedDepth", T_colour_depth=T_COLOUR_DEPTH)
        repsam = extract(sources["ros1 rgb8+16UC1, registered"], tmp / "repsam")
        base = _time_source(repsam, args.repeats)
        rows.append({"source": "repsam layout (same frames)", **base, "first_frame_x": 1.0, "fps_x": 1.0})
        for label, path in sources.items():
            r = _time_source(path, args.repeats)
            rows.append({"source": label, **r, "first_frame_x": r["first_frame_ms"] / base["first_frame_ms"],
                         "fps_x": r["fps"] / base["fps"]})
    cols = ["source", "frames", "open_ms", "first_frame_ms", "fps", "first_frame_x", "fps_x"]
    print(f"{W}x{H} colour and depth, {args.frames} pairs, median of {args.repeats} runs; "
          "first_frame_x / fps_x: ratio to the repsam layout in this run")
    print(table(rows, cols))
    out = write_result("bench_recording", {"benchmark": "bench_recording", "machine": machine_info(),
                                            "size": [W, H], "frames": args.frames, "repeats": args.repeats,
                                            "rows": rows})
    print(f"wrote {out}")


def _cycled(rig, args):
    """The rig with its colour frames cycled to --frames (for the aligned recording)."""
    from tests.fixtures.recordings import Rig

    return Rig([rig.colour[i % args.distinct] for i in range(args.frames)], [], rig.colour_k, rig.colour_k)


if __name__ == "__main__":
    main()

"""CLI: look into a robot recording, or extract it into the repsam layout.

    python -m backend.data.recording inspect robot.bag
    python -m backend.data.recording extract robot.bag --out datasets/robot --every 5
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from backend.data.recording.config import RecordingConfig
from backend.data.recording.extract import extract
from backend.data.recording.report import format_report, inspect_recording
from backend.errors import RepSAMError


def _config(args: argparse.Namespace) -> RecordingConfig:
    return RecordingConfig(colour_topic=args.colour_topic, depth_topic=args.depth_topic, tolerance_ms=args.tolerance_ms,
                           depth_scale=args.depth_scale, start_s=args.start, end_s=args.end,
                           every=getattr(args, "every", 1), rate_hz=getattr(args, "rate", None),
                           time_source=args.time_source)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m backend.data.recording", description=__doc__.split("\n")[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    for name, text in (("inspect", "print streams, rates, sizes, encodings, the pairing and what is missing"),
                       ("extract", "write the repsam layout (+ provenance.json) from the recording's frames")):
        s = sub.add_parser(name, help=text)
        s.add_argument("bag", type=Path, help=".bag / .mcap / .db3 file or ROS 2 bag folder")
        s.add_argument("--colour-topic", "--color-topic", dest="colour_topic")
        s.add_argument("--depth-topic")
        s.add_argument("--tolerance-ms", type=float, default=RecordingConfig.tolerance_ms,
                       help="largest colour/depth time difference that pairs (default %(default)s ms)")
        s.add_argument("--time-source", choices=("bag", "header"), default="bag",
                       help="pair by bag (arrival) time from the index, or by header stamps (reads every image once)")
        s.add_argument("--depth-scale", type=float, help="metres per depth unit (default: recording's, or 0.001)")
        s.add_argument("--start", type=float, help="seconds from the recording's start")
        s.add_argument("--end", type=float, help="seconds from the recording's start")
        if name == "inspect":
            s.add_argument("--json", action="store_true", help="print the report as JSON")
        else:
            s.add_argument("--out", type=Path, required=True, help="output folder, e.g. datasets/<name>")
            s.add_argument("--every", type=int, default=1, help="keep every N-th pair")
            s.add_argument("--rate", type=float, help="keep at most this many pairs per second")
            s.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    args = p.parse_args(argv)
    try:
        cfg = _config(args)
        if args.cmd == "inspect":
            rep = inspect_recording(args.bag, cfg)
            print(json.dumps(rep, indent=1) if args.json else format_report(rep))
            return 0 if "problem" not in rep else 1
        t0 = time.perf_counter()
        out = extract(args.bag, args.out, config=cfg, overwrite=args.overwrite,
                      progress=lambda i, n: print(f"\r{i}/{n} frames", end="", file=sys.stderr, flush=True))
        print(f"\nwrote {out} ({time.perf_counter() - t0:.1f} s); open it with --data-root {out.parent}",
              file=sys.stderr)
        return 0
    except (RepSAMError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

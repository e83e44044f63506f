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

from backend.config_cli import Flag, add_config_flags, config_values, flag_fields
from backend.data.recording.config import RecordingConfig
from backend.data.recording.extract import extract
from backend.data.recording.report import format_report, inspect_recording
from backend.errors import RepSAMError


# RecordingConfig fields offered as flags (extract also subsamples), and where a flag's name differs from the field's
READ_FIELDS = ["colour_topic", "depth_topic", "tolerance_ms", "time_source", "depth_scale", "start_s", "end_s"]
EXTRACT_FIELDS = [*READ_FIELDS, "every", "rate_hz"]
FLAGS = {"colour_topic": Flag(aliases=("--color-topic",)), "start_s": Flag("--start"), "end_s": Flag("--end"),
         "rate_hz": Flag("--rate")}


def _config(args: argparse.Namespace) -> RecordingConfig:
    fields = EXTRACT_FIELDS if args.cmd == "extract" else READ_FIELDS
    return RecordingConfig(**config_values(args, flag_fields(RecordingConfig, fields, flags=FLAGS)))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m backend.data.recording", description=__doc__.split("\n")[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    for name, text in (("inspect", "print streams, rates, sizes, encodings, the pairing and what is missing"),
                       ("extract", "write the repsam layout (+ provenance.json) from the recording's frames")):
        s = sub.add_parser(name, help=text)
        s.add_argument("bag", type=Path, help=".bag / .mcap / .db3 file or ROS 2 bag folder")
        add_config_flags(s, RecordingConfig, EXTRACT_FIELDS if name == "extract" else READ_FIELDS, flags=FLAGS)
        if name == "inspect":
            s.add_argument("--json", action="store_true", help="print the report as JSON")
        else:
            s.add_argument("--out", type=Path, required=True, help="output folder, e.g. datasets/<name>")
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

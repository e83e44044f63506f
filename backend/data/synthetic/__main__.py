"""CLI: render synthetic RGB-D datasets.

    python -m backend.data.synthetic --domain transparent --n 200 --out datasets/synth/transparent --seed 0
    python -m backend.data.synthetic --domain all --n 100 --out datasets/synth --workers 2
    python -m backend.data.synthetic --demo --out datasets/demo
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from backend.data.synthetic.domains import ALL_DOMAINS
from backend.data.synthetic.generate import DEMO_FRAMES, ensure_demo, generate
from backend.errors import RepSAMError


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m backend.data.synthetic", description=__doc__.split("\n")[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--domain", choices=[*ALL_DOMAINS, "all"], help="domain to render ('all' writes <out>/<domain>)")
    p.add_argument("--n", type=int, default=100, help="frames per domain (default 100)")
    p.add_argument("--out", type=Path, required=True, help="output dataset folder")
    p.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--workers", type=int, default=1, help="worker processes (output does not depend on it)")
    p.add_argument("--splits", default="0.8,0.1,0.1",
                   help="train,val,test shares of the repsam layout's splits (whole scenes per split)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset written by this tool")
    p.add_argument("--demo", action="store_true", help=f"write the studio's demo set ({DEMO_FRAMES} frames per domain)")
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    try:
        if args.demo:
            root = ensure_demo(args.out, workers=args.workers, progress=True)
            print(f"demo set ready in {root} ({time.perf_counter() - t0:.1f} s)")
            return 0
        if args.domain is None:
            p.error("--domain is required unless --demo is given")
        domains = ALL_DOMAINS if args.domain == "all" else (args.domain,)
        try:
            splits = tuple(float(v) for v in args.splits.split(","))
        except ValueError:
            p.error(f"--splits must be three numbers like 0.5,0.2,0.3, got {args.splits!r}")
        for d in domains:
            out = args.out / d if args.domain == "all" else args.out
            generate(d, args.n, out, seed=args.seed, width=args.width, height=args.height, workers=args.workers,
                     overwrite=args.overwrite, progress=True, splits=splits)
            print(f"wrote {args.n} {d} frames to {out}")
    except RepSAMError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"done in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""RepSAM Studio: `python app.py` serves the studio (viser) in a browser.

It opens the engine on a data root and a workspace, makes sure the demo dataset exists (generated on first
start), starts a local job worker unless --no-worker, and prints the URL once it is ready.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from pathlib import Path

from backend.api import Engine, EngineConfig
from repsam_ui.server import Studio, StudioConfig


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="app.py", description="RepSAM Studio: segment RGB-D scenes with SAM, "
                                "compare zero-shot / LoRA / RepSAM, inspect per-layer CKA, launch fine-tunes.")
    p.add_argument("--data-root", type=Path, default=Path("datasets"),
                   help="datasets are listed and opened only under this folder (default: datasets)")
    p.add_argument("--workspace", type=Path, default=Path("sessions"),
                   help="jobs database, runs, annotation sessions and caches (default: sessions)")
    p.add_argument("--model", action="append", default=None, metavar="NAME_OR_PATH",
                   help="model to offer: a registry name (sam-tiny, sam-vit-b, ...) or a path to a real SAM "
                        "checkpoint; repeatable (default: sam-tiny)")
    p.add_argument("--host", default="127.0.0.1", help="interface to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8080, help="port (0 = any free port; default 8080)")
    p.add_argument("--no-worker", action="store_true", help="do not start a local job worker process")
    p.add_argument("--device", default="cpu", help="torch device for interactive inference (default cpu)")
    p.add_argument("--max-points", type=int, default=200_000, help="points sent to the browser per frame")
    p.add_argument("--no-demo", action="store_true", help="do not generate the demo dataset when it is missing")
    return p.parse_args(argv)


def ensure_demo(data_root: Path) -> Path:
    """Generate <data root>/demo/<domain>/ on first start (the engine's synthetic domains); reused afterwards."""
    from backend.data.synthetic import ensure_demo as _ensure_demo  # the renderer: only when the demo is wanted

    return _ensure_demo(data_root / "demo")


def build_engine(args: argparse.Namespace) -> Engine:
    models = tuple(args.model) if args.model else ("sam-tiny",)
    # checkpoint folders, and exported annotation sessions (so the Scene tab can open them like any dataset)
    extra = tuple(sorted({Path(m).expanduser().resolve().parent for m in models if Path(m).expanduser().exists()}))
    extra += (args.workspace / "annotations",)
    cfg = EngineConfig(data_root=args.data_root, workspace=args.workspace, models=models, device=args.device,
                       extra_roots=extra)
    return Engine(cfg)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())  # a clean stop (worker and server) on SIGTERM too
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    args.data_root.mkdir(parents=True, exist_ok=True)
    if not args.no_demo:
        print("checking the demo dataset (generated on first start, takes a while once)...", flush=True)
        ensure_demo(args.data_root)
    engine = build_engine(args)
    if not args.no_worker:
        engine.start_worker()
    studio = Studio(engine, host=args.host, port=args.port, config=StudioConfig(max_display_points=args.max_points))
    print(f"RepSAM Studio ready: {studio.url}", flush=True)
    try:
        done.wait()
    except KeyboardInterrupt:
        pass
    finally:
        studio.stop()
        engine.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""RepSAM Studio: `python app.py` serves the studio (viser) in a browser.

It opens the engine on a data root and a workspace, makes sure the demo dataset exists (generated on first
start), starts the studio and its warm start (`repsam_ui.startup`: torch, the compared models and the default
frame's embeddings load in the background while the page opens), a local job worker unless --no-worker, and
prints the URL; nothing before the URL imports torch.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import time
from pathlib import Path

from backend.api import Engine, EngineConfig
from backend.errors import RepSAMError
from repsam_ui.server import Studio, StudioConfig
from repsam_ui.startup import WarmStart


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
    p.add_argument("--host", default="127.0.0.1", help="interface to bind (default 127.0.0.1: this machine only; "
                   "any other needs --allow-remote)")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow binding a non-loopback host: the studio has NO authentication, so anyone who can reach "
                        "the port can read the data root and launch jobs")
    p.add_argument("--port", type=int, default=8080, help="port (0 = any free port; default 8080)")
    p.add_argument("--no-worker", action="store_true", help="do not start a local job worker process")
    p.add_argument("--device", default="cpu", help="torch device for interactive inference (default cpu)")
    p.add_argument("--max-points", type=int, default=200_000, help="points sent to the browser per frame")
    p.add_argument("--no-demo", action="store_true", help="do not generate the demo dataset when it is missing")
    p.add_argument("--backend", choices=("torch", "onnxruntime", "openvino"), default="torch",
                   help="what computes image embeddings: torch, or the exported adapter-merged encoder in onnxruntime "
                        "or OpenVINO (exported once into <workspace>/cache/onnx; docs/results.md#cpu-backends)")
    p.add_argument("--no-merged-adapters", action="store_true",
                   help="run PEFT adapters unmerged on the shared base (less memory: no merged copy of the encoder "
                        "per adapter; slower embeddings, the same masks)")
    p.add_argument("--no-warm-start", action="store_true",
                   help="do nothing in the background at start (by default the compared models load and embed the "
                        "default frame while the page opens; without it the first click does that work)")
    return p.parse_args(argv)


LOOPBACK = ("127.0.0.1", "localhost", "::1")


def check_host(host: str, allow_remote: bool) -> str | None:
    """The warning to print for `host`, or None for loopback; SystemExit when remote binding was not allowed."""
    if host in LOOPBACK or host.startswith("127."):
        return None
    msg = (f"WARNING: binding {host!r} serves RepSAM Studio beyond this machine. The studio has no authentication: "
           "anyone who can reach the port can browse the data root, read the workspace and launch jobs.")
    if not allow_remote:
        raise SystemExit(f"{msg}\nRefusing to start: pass --allow-remote to accept this, or bind 127.0.0.1 "
                         "(and reach it through an SSH tunnel).")
    return msg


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
                       extra_roots=extra, merged_adapters=not args.no_merged_adapters,
                       backend=args.backend)
    return Engine(cfg)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    warning = check_host(args.host, args.allow_remote)
    if warning:
        print(warning, file=sys.stderr, flush=True)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())  # a clean stop (worker and server) on SIGTERM too
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    args.data_root.mkdir(parents=True, exist_ok=True)
    if not args.no_demo:
        print("checking the demo dataset (generated on first start, takes a while once)...", flush=True)
        ensure_demo(args.data_root)
    try:
        engine = build_engine(args)
        engine.queue  # noqa: B018 - opens (and checks) the job database now, not in the first click's callback
    except RepSAMError as exc:  # a damaged job database, an unusable workspace: say which file and what to do
        print(f"error: {exc}", file=sys.stderr, flush=True)
        return 2
    studio = Studio(engine, host=args.host, port=args.port, config=StudioConfig(max_display_points=args.max_points))
    if not args.no_warm_start:  # while the page loads: torch, the models, the default frame's embeddings
        studio.hold_new_tabs(WarmStart(studio).start().ready)
    if not args.no_worker:
        try:
            engine.start_worker()
        except RepSAMError as exc:
            studio.stop()
            engine.close()
            print(f"error: {exc}", file=sys.stderr, flush=True)
            return 2
    print(f"RepSAM Studio ready: {studio.url}", flush=True)
    try:
        done.wait()
    except KeyboardInterrupt:
        pass
    finally:
        studio.stop()
        engine.close()
    return 0


def exit_now(code: int, *, grace_s: float = 5.0) -> None:
    """Exit with `code` once the worker and the server have stopped: background threads still computing (a model
    load, an embedding: minutes on a loaded machine, and nothing they write is half-written) get `grace_s`, then
    the process ends without waiting for them."""
    deadline = time.monotonic() + grace_s
    for t in threading.enumerate():
        if t is not threading.main_thread() and not t.daemon:
            t.join(max(0.0, deadline - time.monotonic()))
    if any(t.is_alive() and not t.daemon for t in threading.enumerate() if t is not threading.main_thread()):
        print("stopping without waiting for the background work still running", file=sys.stderr, flush=True)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    exit_now(main())

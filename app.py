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
from backend.config_cli import Flag, add_config_flags, config_values, flag_fields
from backend.errors import RepSAMError
from repsam_ui.server import Studio, StudioConfig
from repsam_ui.startup import WarmStart


# the config fields offered as flags (their help is the field's), and where a flag's name differs from the field's
ENGINE_FIELDS = ["data_root", "workspace", "models", "device", "backend", "merged_adapters"]
ENGINE_FLAGS = {"models": Flag("--model", metavar="NAME_OR_PATH")}
STUDIO_FIELDS = ["max_display_points"]
STUDIO_FLAGS = {"max_display_points": Flag("--max-points")}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="app.py", description="RepSAM Studio: segment RGB-D scenes with SAM, "
                                "compare zero-shot / LoRA / RepSAM, inspect per-layer CKA, launch fine-tunes.")
    add_config_flags(p, EngineConfig, ENGINE_FIELDS, flags=ENGINE_FLAGS)
    p.add_argument("--host", default="127.0.0.1", help="interface to bind (default 127.0.0.1: this machine only; "
                   "any other needs --allow-remote)")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow binding a non-loopback host: the studio has NO authentication, so anyone who can reach "
                        "the port can read the data root and launch jobs")
    p.add_argument("--port", type=int, default=8080, help="port (0 = any free port; default 8080)")
    p.add_argument("--no-worker", action="store_true", help="do not start a local job worker process")
    add_config_flags(p, StudioConfig, STUDIO_FIELDS, flags=STUDIO_FLAGS)
    p.add_argument("--no-demo", action="store_true", help="do not generate the demo dataset when it is missing")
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
    values = config_values(args, flag_fields(EngineConfig, ENGINE_FIELDS, flags=ENGINE_FLAGS))
    models = values.get("models", EngineConfig.models)
    # checkpoint folders, and exported annotation sessions (so the Scene tab can open them like any dataset)
    extra = tuple(sorted({Path(m).expanduser().resolve().parent for m in models if Path(m).expanduser().exists()}))
    extra += (Path(values["workspace"]) / "annotations",)
    return Engine(EngineConfig(**values, extra_roots=extra))


def studio_config(args: argparse.Namespace) -> StudioConfig:
    """The StudioConfig of parsed arguments."""
    return StudioConfig(**config_values(args, flag_fields(StudioConfig, STUDIO_FIELDS, flags=STUDIO_FLAGS)))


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
    studio = Studio(engine, host=args.host, port=args.port, config=studio_config(args))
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

"""The worker: claims queued jobs from a workspace's store and runs them on an executor.

    python -m backend.jobs.worker --workspace sessions [--concurrency N] [--heartbeat-timeout S]
                                  [--executor local|ray] [--ray-address ADDR]

One loop: re-queue jobs whose worker went silent, pump the running attempts (logs, exits, cancel
deadlines), heartbeat them, pass on cancel requests, claim more work while slots are free. SIGTERM and
SIGINT stop it cleanly: running attempts are killed with their process groups and put back in the queue
(they resume from their checkpoint on the next worker).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Protocol

from backend.config_cli import Flag, add_config_flags, config_values
from backend.config_json import JsonConfig, require, require_int, require_number, require_str, require_strings
from backend.errors import ConfigError, JobError
from backend.jobs.store import Claim, JobStore
from backend.jobs.warm import WARM_MODULES

__all__ = ["WorkerConfig", "Worker", "Executor", "main"]

EXECUTORS = ("local", "ray")


@dataclass(frozen=True)
class WorkerConfig(JsonConfig):
    """Settings of one worker process (runtime-only: nothing here changes what a job computes). Each field's help
    is also its `python -m backend.jobs.worker` flag's."""

    _tuples = ("data_roots", "model_roots", "out_roots", "warm_kinds", "warm_modules")

    workspace: str = field(default="sessions", metadata={"help": "workspace root holding jobs.sqlite3 and runs/"})
    concurrency: int = field(default=1, metadata={"help": "jobs run at the same time"})
    heartbeat_timeout: float = field(default=30.0, metadata={
        "help": "seconds of silence after which a running job is re-queued"})
    poll_interval: float = field(default=0.1, metadata={
        "help": "seconds between queue polls (bounds submit-to-start latency)"})
    cancel_grace_s: float = field(default=3.0, metadata={
        "help": "seconds a cancelled job may take to stop before it is killed"})
    executor: Literal["local", "ray"] = field(default="local", metadata={
        "help": "local: one child process per job; ray: Ray tasks on a cluster"})
    ray_address: str | None = field(default=None, metadata={
        "help": "Ray cluster address (with --executor ray: 'auto', 'ray://host:10001'; default: a local Ray)"})
    data_roots: tuple[str, ...] = field(default=("datasets",), metadata={
        "help": "jobs read datasets only under this folder (repeatable; the first resolves relative paths)"})
    model_roots: tuple[str, ...] = field(default=(), metadata={
        "help": "a further folder jobs may load models from (repeatable; the workspace's runs and the shipped "
                "adapters are always allowed)"})
    out_roots: tuple[str, ...] = field(default=(), metadata={
        "help": "a further folder jobs may write into (an experiment suite's or grasping run's out folder; "
                "repeatable; the workspace is always allowed)"})
    warm_start: bool = field(default=True, metadata={
        "help": "start jobs of kinds that run a model as forks of a process with torch imported (Linux; saves "
                "~8 CPU-s per job); --no-warm-start starts every job as a new interpreter"})
    warm_up_first: bool = field(default=False, metadata={
        "help": "start the warm process before serving the queue (the worker registers once it is ready); default: "
                "at the first warm job, which waits for it (unstarted, at most --warm-wait s) instead of importing "
                "the same modules a second time in a cold start"})
    warm_wait_s: float = field(default=120.0, metadata={
        "help": "seconds a warm job waits for the warm process to come up before it starts cold instead"})
    warm_kinds: tuple[str, ...] = field(default=(), metadata={
        "help": "a further job kind to start warm (repeatable; diagnostics, e.g. sleep)"})
    warm_modules: tuple[str, ...] = field(default=WARM_MODULES, metadata={
        "help": "a module the warm process imports before its first fork (repeatable; replaces the default list)"})

    def __post_init__(self) -> None:
        c = "WorkerConfig"
        for name in ("data_roots", "model_roots", "out_roots"):
            roots = require_strings(getattr(self, name), c, name, max_items=64)
            object.__setattr__(self, name, tuple(str(Path(r).expanduser().resolve()) for r in roots))
        for name in ("warm_kinds", "warm_modules"):
            object.__setattr__(self, name, tuple(require_strings(getattr(self, name), c, name, max_items=64)))
        require_str(self.workspace, c, "workspace", empty_ok=False)
        require_int(self.concurrency, c, "concurrency", lo=1, hi=1024)
        require_number(self.heartbeat_timeout, c, "heartbeat_timeout", lo=0.5, hi=3600)
        require_number(self.poll_interval, c, "poll_interval", lo=0.001, hi=self.heartbeat_timeout / 4)
        require_number(self.cancel_grace_s, c, "cancel_grace_s", lo=0, hi=3600)
        require_number(self.warm_wait_s, c, "warm_wait_s", lo=0, hi=3600)
        require(self.executor in EXECUTORS, c, "executor", f"must be one of {list(EXECUTORS)}, got {self.executor!r}")
        require_str(self.ray_address, c, "ray_address", empty_ok=False, none_ok=True)
        require(self.ray_address is None or self.executor == "ray", c, "ray_address",
                f"is only used with executor='ray', got {self.ray_address!r} with executor={self.executor!r}")

    @property
    def heartbeat_interval(self) -> float:
        """Seconds between heartbeats: a quarter of the timeout, at most 2 s."""
        return min(2.0, self.heartbeat_timeout / 4)


class Executor(Protocol):
    """What the worker loop needs from an executor (local processes or Ray)."""

    name: str

    def running(self) -> list[Claim]: ...

    def start(self, claim: Claim) -> None: ...

    def cancel(self, job_id: int) -> None: ...

    def kill(self, job_id: int, *, reason: str) -> None: ...

    def poll(self) -> list[int]: ...

    def shutdown(self) -> None: ...


class Worker:
    """One worker loop over one store.

    Args:
        config: the worker's settings.
        executor: an executor to use instead of the one `config.executor` names (tests, embedding).
    """

    def __init__(self, config: WorkerConfig, *, executor: Executor | None = None) -> None:
        self.config = config
        self.workspace = Path(config.workspace).resolve()
        self.store = JobStore.for_workspace(self.workspace)
        self.id = f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:6]}"
        self.executor = executor if executor is not None else self._make_executor()
        self._stop = threading.Event()
        self.jobs_finished = 0

    def _make_executor(self) -> Executor:
        if self.config.executor == "ray":
            from backend.jobs.ray_executor import RayExecutor

            return RayExecutor(self.store, self.workspace, address=self.config.ray_address,
                               cancel_grace_s=self.config.cancel_grace_s, data_roots=self.config.data_roots,
                               model_roots=self.config.model_roots, out_roots=self.config.out_roots)
        from backend.jobs.process import ProcessExecutor

        return ProcessExecutor(self.store, self.workspace, cancel_grace_s=self.config.cancel_grace_s,
                               data_roots=self.config.data_roots, model_roots=self.config.model_roots,
                               out_roots=self.config.out_roots, warm_start=self.config.warm_start,
                               warm_kinds=self.config.warm_kinds, warm_modules=self.config.warm_modules,
                               warm_wait_s=self.config.warm_wait_s)

    def stop(self) -> None:
        """Ask the loop to stop after its current turn (safe from signal handlers and other threads)."""
        self._stop.set()

    def run(self, *, max_seconds: float | None = None) -> None:
        """Serve the queue until `stop()` (or SIGTERM/SIGINT via `main`), then shut the executor down."""
        cfg = self.config
        self.store.register_worker(self.id, host=socket.gethostname(), pid=os.getpid(),
                                   executor=self.executor.name, concurrency=cfg.concurrency)
        end = None if max_seconds is None else time.monotonic() + max_seconds
        last_beat = 0.0
        try:
            while not self._stop.is_set() and (end is None or time.monotonic() < end):
                self.store.expire(timeout=cfg.heartbeat_timeout)
                self.jobs_finished += len(self.executor.poll())
                if time.monotonic() - last_beat >= cfg.heartbeat_interval:
                    last_beat = time.monotonic()
                    self._heartbeat()
                self._pass_on_cancels()
                while len(self.executor.running()) < cfg.concurrency and not self._stop.is_set():
                    claim = self.store.claim(self.id)
                    if claim is None:
                        break
                    self.executor.start(claim)
                self._stop.wait(cfg.poll_interval)
        finally:
            self.executor.shutdown()
            self.store.worker_heartbeat(self.id, stopped=True)

    def _heartbeat(self) -> None:
        for claim in self.executor.running():
            if not self.store.heartbeat(claim.job_id, claim.lease):
                self.executor.kill(claim.job_id, reason="job was taken from this worker (heartbeat expired or "
                                                        "it was cancelled); stopping this attempt")
        self.store.worker_heartbeat(self.id)

    def _pass_on_cancels(self) -> None:
        running = self.executor.running()
        if not running:
            return
        for claim in running:
            if self.store.cancel_requested(claim.job_id, claim.lease):
                self.executor.cancel(claim.job_id)


def _watch_parent(worker: Worker, parent_pid: int) -> None:
    def watch() -> None:
        while not worker._stop.is_set():
            if os.getppid() != parent_pid:
                worker.stop()
                return
            time.sleep(0.5)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _parse(argv: list[str] | None) -> tuple[WorkerConfig, int | None]:
    parser = argparse.ArgumentParser(prog="python -m backend.jobs.worker",
                                     description="Run queued RepSAM Studio jobs of a workspace.")
    dests = add_config_flags(parser, WorkerConfig, flags={
        "cancel_grace_s": Flag("--cancel-grace"), "data_roots": Flag("--data-root", metavar="DIR"),
        "model_roots": Flag("--model-root", metavar="DIR"), "out_roots": Flag("--out-root", metavar="DIR"),
        "warm_kinds": Flag("--warm-kind", metavar="KIND"), "warm_modules": Flag("--warm-module", metavar="MODULE"),
        "warm_wait_s": Flag("--warm-wait")})
    parser.add_argument("--exit-with-parent", type=int, default=None, metavar="PID",
                        help="stop cleanly when process PID (the studio that started this worker) is gone")
    args = parser.parse_args(argv)
    try:
        config = WorkerConfig.from_dict(config_values(args, dests))
    except ConfigError as exc:
        parser.error(str(exc))
        raise  # unreachable
    return config, args.exit_with_parent


def main(argv: list[str] | None = None) -> int:
    """CLI entry point; returns the exit code."""
    config, parent_pid = _parse(argv)
    try:
        worker = Worker(config)
    except JobError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: worker.stop())
    if parent_pid is not None:
        _watch_parent(worker, parent_pid)
    if config.warm_up_first and hasattr(worker.executor, "warm_up"):
        worker.executor.warm_up(wait=True)
    print(json.dumps({"event": "worker_started", "id": worker.id, **config.to_dict()}), flush=True)
    worker.run()
    print(json.dumps({"event": "worker_stopped", "id": worker.id, "jobs_finished": worker.jobs_finished}),
          flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

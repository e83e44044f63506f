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
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol

from backend.errors import JobError
from backend.jobs.store import Claim, JobStore

__all__ = ["WorkerConfig", "Worker", "Executor", "main"]

EXECUTORS = ("local", "ray")


@dataclass(frozen=True)
class WorkerConfig:
    """Settings of one worker process (runtime-only: nothing here changes what a job computes)."""

    workspace: str = "sessions"  # Workspace root holding jobs.sqlite3 and the runs/ folders.
    concurrency: int = 1  # Jobs run at the same time by this worker.
    heartbeat_timeout: float = 30.0  # A running job whose worker is silent this long (s) is re-queued.
    poll_interval: float = 0.1  # Seconds between loop turns (bounds submit-to-start latency).
    cancel_grace_s: float = 3.0  # Seconds a cancelled job may take to stop before it is killed.
    executor: str = "local"  # "local" (child processes) or "ray" (tasks on a Ray cluster).
    ray_address: str | None = None  # Ray cluster to connect to ("auto", "ray://host:10001"); None: local Ray.
    data_roots: tuple[str, ...] = ("datasets",)  # Jobs read datasets only under these (the first: relative paths).
    model_roots: tuple[str, ...] = ()  # Further folders jobs may read models from (besides workspace, shipped).
    out_roots: tuple[str, ...] = ()  # Further folders jobs may write (a suite's or grasping run's `out`).

    def __post_init__(self) -> None:
        for name in ("data_roots", "model_roots", "out_roots"):
            roots = getattr(self, name)
            if isinstance(roots, str) or not all(isinstance(r, str) and r for r in roots):
                raise ValueError(f"{name} must be a list of folder paths, got {roots!r}")
            object.__setattr__(self, name, tuple(str(Path(r).expanduser().resolve()) for r in roots))
        if not isinstance(self.workspace, str) or not self.workspace:
            raise ValueError(f"workspace must be a non-empty path, got {self.workspace!r}")
        if not isinstance(self.concurrency, int) or isinstance(self.concurrency, bool) or self.concurrency < 1:
            raise ValueError(f"concurrency must be an integer >= 1, got {self.concurrency!r}")
        if not 0.5 <= float(self.heartbeat_timeout) <= 3600:
            raise ValueError(f"heartbeat_timeout must be in [0.5, 3600] s, got {self.heartbeat_timeout!r}")
        if not 0.001 <= float(self.poll_interval) <= float(self.heartbeat_timeout) / 4:
            raise ValueError(f"poll_interval must be in [0.001 s, heartbeat_timeout / 4], got {self.poll_interval!r}")
        if not float(self.cancel_grace_s) >= 0:
            raise ValueError(f"cancel_grace_s must be >= 0, got {self.cancel_grace_s!r}")
        if self.executor not in EXECUTORS:
            raise ValueError(f"executor must be one of {list(EXECUTORS)}, got {self.executor!r}")
        if self.ray_address is not None and self.executor != "ray":
            raise ValueError("ray_address is only used with executor='ray'")

    @property
    def heartbeat_interval(self) -> float:
        """Seconds between heartbeats: a quarter of the timeout, at most 2 s."""
        return min(2.0, self.heartbeat_timeout / 4)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> WorkerConfig:
        """Inverse of `to_dict`; unknown fields raise ValueError."""
        unknown = sorted(set(data) - set(cls.__dataclass_fields__))
        if unknown:
            raise ValueError(f"unknown worker setting(s) {unknown}")
        return cls(**data)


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
                               out_roots=self.config.out_roots)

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
    parser.add_argument("--workspace", default="sessions", help="workspace root (default: sessions)")
    parser.add_argument("--concurrency", type=int, default=1, help="jobs run at the same time (default: 1)")
    parser.add_argument("--heartbeat-timeout", type=float, default=30.0,
                        help="seconds of silence after which a running job is re-queued (default: 30)")
    parser.add_argument("--poll-interval", type=float, default=0.1, help="seconds between queue polls")
    parser.add_argument("--cancel-grace", type=float, default=3.0,
                        help="seconds a cancelled job may take to stop before it is killed (default: 3)")
    parser.add_argument("--executor", choices=EXECUTORS, default="local",
                        help="local: one child process per job; ray: Ray tasks on a cluster")
    parser.add_argument("--ray-address", default=None, help="Ray cluster address (with --executor ray)")
    parser.add_argument("--data-root", action="append", default=None, metavar="DIR",
                        help="jobs read datasets only under this folder (repeatable; default: datasets)")
    parser.add_argument("--model-root", action="append", default=[], metavar="DIR",
                        help="a further folder jobs may load models from (repeatable; the workspace's runs and "
                             "the shipped adapters are always allowed)")
    parser.add_argument("--out-root", action="append", default=[], metavar="DIR",
                        help="a further folder jobs may write into (an experiment suite's or grasping run's out "
                             "folder; repeatable; the workspace is always allowed)")
    parser.add_argument("--exit-with-parent", type=int, default=None, metavar="PID",
                        help="stop cleanly when process PID (the studio that started this worker) is gone")
    args = parser.parse_args(argv)
    try:
        config = WorkerConfig(workspace=args.workspace, concurrency=args.concurrency,
                              heartbeat_timeout=args.heartbeat_timeout, poll_interval=args.poll_interval,
                              cancel_grace_s=args.cancel_grace, executor=args.executor,
                              ray_address=args.ray_address, data_roots=tuple(args.data_root or ("datasets",)),
                              model_roots=tuple(args.model_root), out_roots=tuple(args.out_root))
    except ValueError as exc:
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
    print(json.dumps({"event": "worker_started", "id": worker.id, **config.to_dict()}), flush=True)
    worker.run()
    print(json.dumps({"event": "worker_stopped", "id": worker.id, "jobs_finished": worker.jobs_finished}),
          flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

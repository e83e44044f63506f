"""Start and stop a worker subprocess for the studio (training never runs in the UI process).

    worker = start_worker_process("sessions", concurrency=1)
    ...
    worker.stop()   # SIGTERM: running jobs are killed and re-queued; also registered with atexit

The worker stops by itself when the process that started it dies (`--exit-with-parent`), so a killed
studio leaves no worker behind.
"""

from __future__ import annotations

import atexit
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import backend
from backend.errors import JobError

__all__ = ["WorkerProcess", "start_worker_process"]

_PROJECT_ROOT = str(Path(backend.__file__).resolve().parent.parent)


class WorkerProcess:
    """Handle on a worker subprocess (`python -m backend.jobs.worker`).

    Attributes:
        popen: the subprocess.
        log_path: file receiving the worker's own stdout/stderr.
    """

    def __init__(self, popen: subprocess.Popen, log_path: Path) -> None:
        self.popen = popen
        self.log_path = log_path

    @property
    def pid(self) -> int:
        """OS pid of the worker."""
        return self.popen.pid

    @property
    def alive(self) -> bool:
        """True while the worker process runs."""
        return self.popen.poll() is None

    def stop(self, *, timeout: float = 10.0) -> int:
        """Stop the worker cleanly (SIGTERM; SIGKILL after `timeout` s). Idempotent.

        Returns:
            The worker's exit status.
        """
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
            try:
                self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
        return self.popen.returncode

    def kill(self) -> None:
        """SIGKILL the worker (its jobs' processes die with it; the jobs are re-queued by heartbeat expiry)."""
        if self.popen.poll() is None:
            self.popen.kill()
            self.popen.wait()

    def __enter__(self) -> WorkerProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def start_worker_process(workspace: str | os.PathLike[str], *, concurrency: int = 1,
                         heartbeat_timeout: float = 30.0, poll_interval: float = 0.1,
                         executor: str = "local", ray_address: str | None = None,
                         log_path: str | os.PathLike[str] | None = None, exit_with_parent: bool = True,
                         ready_timeout: float = 30.0, data_roots: tuple[str | os.PathLike[str], ...] = (),
                         model_roots: tuple[str | os.PathLike[str], ...] = (),
                         out_roots: tuple[str | os.PathLike[str], ...] = (), warm_start: bool = True,
                         warm_kinds: tuple[str, ...] = (), warm_modules: tuple[str, ...] | None = None,
                         warm_up_first: bool = False, warm_wait_s: float | None = None) -> WorkerProcess:
    """Start `python -m backend.jobs.worker` on a workspace and wait until it serves the queue.

    Args:
        workspace: workspace root (holds jobs.sqlite3).
        concurrency: jobs it runs at the same time.
        heartbeat_timeout: seconds of silence after which its running jobs are re-queued by other workers.
        poll_interval: seconds between its queue polls.
        executor: "local" or "ray".
        ray_address: Ray cluster address (executor "ray" only).
        log_path: where its stdout/stderr go (default `<workspace>/logs/worker-<time>.log`).
        exit_with_parent: stop the worker when this process dies.
        ready_timeout: seconds to wait for it to register in the store.
        data_roots: folders its jobs may read datasets from (empty: the worker's default, `datasets`).
        model_roots: further folders its jobs may load models from.
        out_roots: further folders its jobs may write into (besides the workspace).
        warm_start: start jobs of warm kinds as forks of a process with torch imported (`backend.jobs.warm`).
        warm_kinds: further kinds to start warm (diagnostics, tests).
        warm_modules: what that process imports (None: `backend.jobs.warm.WARM_MODULES`).
        warm_up_first: start that process before serving (registration, and so this call, waits for it).
        warm_wait_s: how long a warm job waits for that process before it starts cold (None: the worker's default).

    Returns:
        A handle; call `.stop()` when done (also done at interpreter exit).

    Raises:
        JobError: the worker exited or did not come up within `ready_timeout`.
    """
    workspace = Path(workspace).resolve()
    if log_path is None:
        log_path = workspace / "logs" / f"worker-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}.log"
    log_path = Path(log_path)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "backend.jobs.worker", "--workspace", str(workspace),
           "--concurrency", str(concurrency), "--heartbeat-timeout", str(heartbeat_timeout),
           "--poll-interval", str(poll_interval), "--executor", executor]
    if ray_address is not None:
        cmd += ["--ray-address", ray_address]
    cmd += [a for r in data_roots for a in ("--data-root", str(Path(r).resolve()))]
    cmd += [a for r in model_roots for a in ("--model-root", str(Path(r).resolve()))]
    cmd += [a for r in out_roots for a in ("--out-root", str(Path(r).resolve()))]
    if not warm_start:
        cmd += ["--no-warm-start"]
    if warm_up_first:
        cmd += ["--warm-up-first"]
    cmd += [a for k in warm_kinds for a in ("--warm-kind", k)]
    cmd += [a for m in (warm_modules or ()) for a in ("--warm-module", m)]
    if warm_wait_s is not None:
        cmd += ["--warm-wait", str(warm_wait_s)]
    if exit_with_parent:
        cmd += ["--exit-with-parent", str(os.getpid())]
    env = dict(os.environ, PYTHONUNBUFFERED="1",
               PYTHONPATH=os.pathsep.join(p for p in (_PROJECT_ROOT, os.environ.get("PYTHONPATH")) if p))
    with open(log_path, "ab") as log_file:
        popen = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log_file, stderr=subprocess.STDOUT,
                                 env=env, cwd=_PROJECT_ROOT)
    handle = WorkerProcess(popen, log_path)
    atexit.register(handle.stop)
    deadline = time.monotonic() + ready_timeout
    while time.monotonic() < deadline:
        if popen.poll() is not None:
            tail = log_path.read_text(encoding="utf-8", errors="replace")[-2000:]
            raise JobError(f"the job worker exited at start (code {popen.returncode}); its log {log_path} "
                           f"ends:\n{tail}")
        if b'"worker_started"' in log_path.read_bytes():
            return handle
        time.sleep(0.05)
    handle.stop()
    raise JobError(f"the job worker did not start within {ready_timeout:g} s; see {log_path}")

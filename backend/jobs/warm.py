"""Warm job starts: a job's child process forked from a server that has torch and friends imported already.

A cold start (`python -m backend.jobs.child`) is a new interpreter that imports torch, transformers and peft before
the job does anything: about 8 CPU-seconds on a 2-core machine, for every job. A kind registered `warm=True`
(everything that runs a model) is started instead through `multiprocessing`'s forkserver, which the worker starts
with `WARM_MODULES` imported, in the background at the first warm job; that job (and any claimed before the
forkserver is ready) waits, unstarted, and is then forked too: the forkserver imports what a cold start would, in
about the same time, so waiting costs no wall time and saves importing everything twice. Each job is a fork of it,
so it starts in milliseconds and shares those modules' memory pages until it writes to them.

What a job sees is the same as a cold start's: its own session and process group (the worker kills the group),
its log file as fds 1 and 2 (C-level output and faulthandler's traces included), /dev/null as stdin, the project on
`sys.path`, and death with its worker: it watches the worker's pid (a pidfd) and exits the moment the worker does;
the forkserver exits too (its end of the worker's pipe closes) and a job dies with it as well (PR_SET_PDEATHSIG).
The exit status comes back through the forkserver: negative for a signal, as `subprocess.Popen.returncode`.

The forkserver imports nothing of the job's own code at start beyond `WARM_MODULES`; the job imports the rest (and
its run function) as a cold start would. Only on Linux (elsewhere every start is cold).
"""

from __future__ import annotations

import multiprocessing
import os
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

__all__ = ["WARM_MODULES", "warm_available", "WarmStarter", "WarmProcess"]

WARM_MODULES: tuple[str, ...] = ("torch", "transformers", "peft", "backend.jobs.warm_imports")
"""What the worker's forkserver imports once (backend.jobs.warm_imports: the model modules every warm kind uses)."""


def warm_available() -> bool:
    """True where warm starts work: Linux with multiprocessing's forkserver."""
    return sys.platform.startswith("linux") and "forkserver" in multiprocessing.get_all_start_methods()


def _release_forkserver() -> None:
    """Close this fork's copy of the write end of the worker's "alive" pipe. multiprocessing hands it to every
    child of the forkserver, and the forkserver exits only when every copy is closed: left open, a job would keep
    the forkserver, and so itself, alive after its worker died."""
    from multiprocessing import forkserver

    server = getattr(forkserver, "_forkserver", None)
    fd = getattr(server, "_forkserver_alive_fd", None)
    if fd is not None:
        try:
            os.close(fd)
        except OSError:
            pass
        server._forkserver_alive_fd = None


def _forked_child(argv: list[str], log_path: str, project_root: str, env: dict[str, str], worker_pid: int) -> None:
    """The body of a warm-started job (runs in a fork of the forkserver): become what a cold start would be, then
    run `backend.jobs.child.main`. Never returns: the process exits with the attempt's exit code."""
    os.setsid()  # its own session and process group, like start_new_session=True
    fd = os.open(log_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.close(null)
    for stream in (sys.stdout, sys.stderr):
        if stream is not None:
            stream.reconfigure(line_buffering=True, write_through=True)
    _release_forkserver()
    os.environ.update(env)
    if project_root not in sys.path:
        sys.path.insert(0, project_root)
    # the parent whose death ends this job is the forkserver (which ends with the worker)
    # and the worker itself is watched: the forkserver outlives it by its interpreter's shutdown, time enough for a
    # job to finish and record an attempt its worker no longer owns
    argv = [*argv, "--parent-pid", str(os.getppid()), "--warm", "--worker-pid", str(worker_pid)]
    code = 1
    try:
        from backend.jobs.child import main

        code = main(argv)
    except SystemExit as exc:  # argparse
        code = exc.code if isinstance(exc.code, int) else 1
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError, AttributeError):
                pass
        os._exit(code)


class WarmProcess:
    """The `subprocess.Popen` surface the executor uses (pid, poll, wait, returncode) over a forked job."""

    def __init__(self, proc: Any) -> None:
        self._proc = proc
        self.pid: int = proc.pid

    @property
    def returncode(self) -> int | None:
        """The exit status once it has ended (negative: killed by that signal), else None."""
        return self._proc.exitcode

    def poll(self) -> int | None:
        """The exit status if it has ended, else None (never blocks)."""
        return self._proc.exitcode

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the end; raises subprocess.TimeoutExpired after `timeout` s."""
        self._proc.join(timeout)
        if self._proc.exitcode is None:
            raise subprocess.TimeoutExpired(f"warm job pid {self.pid}", timeout or 0.0)
        return self._proc.exitcode


def _noop() -> None:
    """The warm-up probe's body: its fork returning proves the forkserver has imported its modules."""


class WarmStarter:
    """Starts warm jobs of one worker process. The forkserver is started by `warm_up()` in a background thread (it
    imports `modules` then, which takes seconds), so the worker loop never waits for it (its heartbeats keep going);
    the executor holds jobs back until it is `ready` (`ProcessExecutor`). It ends with the worker.

    Args:
        modules: what the forkserver imports before the first fork.
    """

    def __init__(self, modules: tuple[str, ...] = WARM_MODULES) -> None:
        self.modules = tuple(modules)
        self._ctx = multiprocessing.get_context("forkserver")
        self._ctx.set_forkserver_preload(list(self.modules))
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: str | None = None  # why warm-up failed (jobs then keep starting cold)

    @property
    def ready(self) -> bool:
        """True once the forkserver has imported its modules and forked once."""
        return self._ready.is_set()

    def warm_up(self) -> None:
        """Start the forkserver in a background thread (once; returns at once)."""
        if self._thread is not None:
            return

        def probe() -> None:
            try:
                p = self._ctx.Process(target=_noop, name="repsam-warm-up")
                p.start()
                p.join()
                self._ready.set()
            except Exception as exc:  # noqa: BLE001 - warm starts are an optimisation: report and stay cold
                self.error = f"{type(exc).__name__}: {exc}"

        self._thread = threading.Thread(target=probe, name="warm-up", daemon=True)
        self._thread.start()

    def wait_ready(self, timeout: float | None = None) -> bool:
        """Block until ready (or `timeout` s); returns `ready`."""
        self.warm_up()
        self._ready.wait(timeout)
        return self.ready

    def start(self, argv: list[str], log_path: Path, *, project_root: str, env: dict[str, str]) -> WarmProcess:
        """Fork one job from the (ready) forkserver: `argv` are `backend.jobs.child`'s arguments without
        --parent-pid; its output is appended to `log_path`; `env` is set in its environment.

        Raises:
            OSError: the forkserver could not be reached.
        """
        proc = self._ctx.Process(target=_forked_child,
                                 args=(list(argv), str(log_path), project_root, dict(env), os.getpid()),
                                 name="repsam-job")
        proc.start()
        return WarmProcess(proc)

"""Local executor: each job attempt runs in its own child process, in its own process group.

A kind registered `warm=True` (backend.jobs.kinds; every kind that runs a model) starts as a fork of the worker's
forkserver, which has torch and friends imported (backend.jobs.warm): milliseconds instead of the ~8 CPU-seconds
a new interpreter spends importing them. The jobs claimed while the forkserver is still coming up wait for it
(unstarted, but heartbeated, cancellable and re-queued on shutdown like running ones), then fork; if it fails or
takes longer than `warm_wait_s`, they start cold. Everything below holds for both starts.

The child's stdout/stderr go to `<run_dir>/logs/attempt-<n>.log` (file descriptors, so C-level output
and faulthandler's trace of a segfault are kept too); the executor tails that file into the store's log
tail. A child that exits without recording an outcome (segfault, OOM kill, os._exit) marks only its job
failed. Cancel is cooperative first (`ctx.progress` raises `Cancelled`), then the process group is
killed after `cancel_grace_s`.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import backend
from backend.errors import ConfigError
from backend.jobs.context import job_dirs
from backend.jobs.kinds import get_kind
from backend.jobs.spec import JobState
from backend.jobs.store import Claim, JobStore

__all__ = ["ProcessExecutor", "describe_exit"]

_PROJECT_ROOT = str(Path(backend.__file__).resolve().parent.parent)


def describe_exit(code: int) -> str:
    """Human-readable reason for a child's exit status (negative: killed by that signal)."""
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        hint = {"SIGSEGV": " (segmentation fault)", "SIGKILL": " (killed, e.g. out of memory)",
                "SIGABRT": " (aborted)", "SIGBUS": " (bus error)"}.get(name, "")
        return f"job process was killed by {name}{hint}"
    return f"job process exited with code {code} without recording a result"


def _append_lines(log_path: Path, lines: list[str]) -> None:
    """Append lines to an attempt's log file."""
    with open(log_path, "a", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")


@dataclass
class _Pending:
    claim: Claim
    log_path: Path
    args: list[str]
    since: float  # time.monotonic() of the claim
    cancelled: bool = False
    gone: bool = False


@dataclass
class _Running:
    claim: Claim
    popen: Any  # subprocess.Popen, or backend.jobs.warm.WarmProcess (the same surface)
    log_path: Path
    offset: int = 0
    partial: bytes = b""
    cancel_since: float | None = None
    killed: bool = False
    extra: list[str] = field(default_factory=list)


class ProcessExecutor:
    """Runs claimed jobs as child processes of the worker.

    Args:
        store: the worker's store handle.
        workspace: the workspace root (run folders live under it).
        cancel_grace_s: seconds a cancelled job gets to stop by itself before its process group is killed.
        warm_start: fork the jobs of warm kinds from a forkserver (backend.jobs.warm) where the platform allows.
        warm_kinds: further kinds to start warm (diagnostics and tests; e.g. "sleep").
        warm_modules: what the forkserver imports (default `backend.jobs.warm.WARM_MODULES`).
        warm_wait_s: the longest a warm job waits for the forkserver to come up before it starts cold (s).
    """

    name = "local"

    def __init__(self, store: JobStore, workspace: Path, *, cancel_grace_s: float = 3.0,
                 data_roots: tuple[str, ...] = (), model_roots: tuple[str, ...] = (),
                 out_roots: tuple[str, ...] = (), warm_start: bool = True, warm_kinds: tuple[str, ...] = (),
                 warm_modules: tuple[str, ...] | None = None, warm_wait_s: float = 120.0) -> None:
        self.store = store
        self.warm_start, self.warm_kinds, self.warm_modules = warm_start, tuple(warm_kinds), warm_modules
        self._warm = None  # backend.jobs.warm.WarmStarter, made at the first warm job
        self.data_roots, self.model_roots, self.out_roots = tuple(data_roots), tuple(model_roots), tuple(out_roots)
        self.workspace = Path(workspace).resolve()
        self.cancel_grace_s = cancel_grace_s
        self._running: dict[int, _Running] = {}
        self._pending: dict[int, _Pending] = {}  # claimed warm jobs waiting for the forkserver
        self.warm_wait_s = warm_wait_s

    def running(self) -> list[Claim]:
        """Claims of the attempts currently running (and of those waiting for the warm forkserver)."""
        return [r.claim for r in self._running.values()] + [p.claim for p in self._pending.values()]

    def start(self, claim: Claim) -> None:
        """Start the child process of one claimed attempt (a warm kind's first jobs wait, unstarted, until the
        forkserver is ready: see `poll`)."""
        run_dir, _ = job_dirs(self.workspace, claim.job_id)
        log_dir = run_dir / "logs"
        log_dir.mkdir(parents=True, exist_ok=True)
        log_path = log_dir / f"attempt-{claim.attempt}.log"
        args = ["--db", str(self.store.path.resolve()), "--workspace", str(self.workspace), "--job",
                str(claim.job_id), "--lease", claim.lease, "--attempt", str(claim.attempt)]
        args += [a for r in self.data_roots for a in ("--data-root", r)]
        args += [a for r in self.model_roots for a in ("--model-root", r)]
        args += [a for r in self.out_roots for a in ("--out-root", r)]
        starter = self._warm_starter() if self._is_warm(claim.kind) else None
        if starter is not None and not starter.ready and starter.error is None:
            # the forkserver imports what a cold start would import, in about the same time: waiting for it costs
            # no wall time and saves a second import's CPU (the worker loop keeps going meanwhile)
            starter.warm_up()
            self._pending[claim.job_id] = _Pending(claim, log_path, args, time.monotonic())
            return
        self._launch(claim, log_path, args, warm=starter is not None)

    def _launch(self, claim: Claim, log_path: Path, args: list[str], *, warm: bool, note: str = "") -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1",
                   PYTHONPATH=os.pathsep.join(p for p in (_PROJECT_ROOT, os.environ.get("PYTHONPATH")) if p))
        if note:
            _append_lines(log_path, [f"[worker] {note}"])  # the pump passes it on to the store
        if warm:
            try:
                popen = self._warm.start(args, log_path, project_root=_PROJECT_ROOT,
                                         env={"PYTHONUNBUFFERED": "1", "PYTHONPATH": env["PYTHONPATH"]})
            except (OSError, EOFError) as exc:  # the forkserver is gone: this job starts cold
                _append_lines(log_path, [f"[worker] warm start failed ({type(exc).__name__}: {exc}); starting it cold"])
            else:
                self.store.set_pid(claim.job_id, claim.lease, popen.pid)
                self._running[claim.job_id] = _Running(claim, popen, log_path)
                return
        cmd = [sys.executable, "-m", "backend.jobs.child", *args, "--parent-pid", str(os.getpid())]
        with open(log_path, "ab") as log_file:
            try:
                popen = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log_file, stderr=subprocess.STDOUT,
                                         env=env, start_new_session=True)  # cwd: the worker's
            except OSError as exc:
                self.store.finish(claim.job_id, claim.lease, JobState.FAILED,
                                  error=f"could not start the job process: {exc}")
                return
        self.store.set_pid(claim.job_id, claim.lease, popen.pid)
        self._running[claim.job_id] = _Running(claim, popen, log_path)

    def _start_pending(self) -> list[int]:
        """Start the waiting jobs whose forkserver is ready (or failed, or kept them `warm_wait_s`: those start
        cold); finish the ones cancelled or taken meanwhile. Returns the ids that ended without starting."""
        ended = []
        for job_id, p in list(self._pending.items()):
            if p.gone:  # taken from this worker (kill): the store has it already
                del self._pending[job_id]
                ended.append(job_id)
            elif p.cancelled or self.store.cancel_requested(job_id, p.claim.lease):
                del self._pending[job_id]
                self.store.finish(job_id, p.claim.lease, JobState.CANCELLED, message="cancelled before it started")
                self._log_now(p.claim, p.log_path, ["[worker] job cancelled before it started"])
                ended.append(job_id)
            elif self._warm.ready:
                del self._pending[job_id]
                self._launch(p.claim, p.log_path, p.args, warm=True)
            elif self._warm.error is not None or time.monotonic() - p.since > self.warm_wait_s:
                del self._pending[job_id]
                why = (f"the warm forkserver failed ({self._warm.error})" if self._warm.error is not None else
                       f"the warm forkserver was not ready after {self.warm_wait_s:g} s")
                self._launch(p.claim, p.log_path, p.args, warm=False, note=f"{why}; starting this job cold")
        return ended

    def _is_warm(self, kind: str) -> bool:
        from backend.jobs.warm import warm_available

        if not self.warm_start or not warm_available():
            return False
        try:
            return kind in self.warm_kinds or get_kind(kind).warm
        except ConfigError:  # an unknown kind starts cold and fails there, with get_kind's own error
            return False

    def _warm_starter(self):
        if self._warm is None:
            from backend.jobs.warm import WARM_MODULES, WarmStarter

            self._warm = WarmStarter(self.warm_modules if self.warm_modules is not None else WARM_MODULES)
        return self._warm

    def warm_up(self, *, wait: bool = False, timeout: float = 600.0) -> bool:
        """Start the warm forkserver now (`wait`: until it is ready, at most `timeout` s) instead of at the first warm
        job. Returns whether it is ready; False also where warm starts are off or unavailable."""
        from backend.jobs.warm import warm_available

        if not self.warm_start or not warm_available():
            return False
        starter = self._warm_starter()
        if wait:
            return starter.wait_ready(timeout)
        starter.warm_up()
        return starter.ready

    def cancel(self, job_id: int) -> None:
        """Ask a running attempt to stop; its process group is killed if it has not within the grace time."""
        if job_id in self._pending:
            self._pending[job_id].cancelled = True
            return
        run = self._running.get(job_id)
        if run is not None and run.cancel_since is None:
            run.cancel_since = time.monotonic()

    def kill(self, job_id: int, *, reason: str) -> None:
        """Kill an attempt's process group now (its lease was lost: someone else owns the job)."""
        if job_id in self._pending:
            self._pending[job_id].gone = True
            return
        run = self._running.get(job_id)
        if run is not None:
            run.extra.append(f"[worker] {reason}")
            self._signal(run, signal.SIGKILL)
            run.killed = True

    def poll(self) -> list[int]:
        """Pump logs, enforce cancel deadlines and finalise exited children.

        Returns:
            Ids of the jobs whose process ended since the last call.
        """
        ended = self._start_pending() if self._pending else []
        now = time.monotonic()
        for job_id, run in list(self._running.items()):
            self._pump(run)
            if run.popen.poll() is None:
                if run.cancel_since is not None and now - run.cancel_since > self.cancel_grace_s and not run.killed:
                    run.extra.append(f"[worker] cancel: job did not stop within {self.cancel_grace_s:g} s; killed")
                    self._signal(run, signal.SIGKILL)
                    run.killed = True
                continue
            self._signal(run, signal.SIGKILL)  # leftovers of its process group (e.g. data loader processes)
            self._finalise(run)
            del self._running[job_id]
            ended.append(job_id)
        return ended

    def shutdown(self, *, timeout: float = 5.0) -> None:
        """Stop every running attempt (SIGTERM, then SIGKILL) and put its job back in the queue (a job still waiting
        for the forkserver goes back unstarted)."""
        for job_id, p in self._pending.items():
            if not p.gone:
                self.store.requeue(job_id, p.claim.lease, reason="re-queued: its worker stopped")
        self._pending.clear()
        for run in self._running.values():
            self._signal(run, signal.SIGTERM)
        deadline = time.monotonic() + timeout
        for run in self._running.values():
            try:
                run.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
            self._signal(run, signal.SIGKILL)
            run.popen.wait()
            self._pump(run, final=True)
            run.extra.append("[worker] worker stopped; job re-queued")
            self._flush_extra(run)
            self.store.requeue(run.claim.job_id, run.claim.lease, reason="re-queued: its worker stopped")
        self._running.clear()

    # ---- internals -------------------------------------------------------------------------------

    @staticmethod
    def _signal(run: _Running, sig: int) -> None:
        try:
            os.killpg(run.popen.pid, sig)  # its own session: the child's pid is its group id
        except (ProcessLookupError, PermissionError):
            if run.popen.poll() is None:  # a warm child forked an instant ago may not have called setsid() yet
                try:
                    os.kill(run.popen.pid, sig)
                except (ProcessLookupError, PermissionError):
                    pass

    def _pump(self, run: _Running, *, final: bool = False) -> None:
        try:
            with open(run.log_path, "rb") as fh:
                fh.seek(run.offset)
                data = fh.read()
        except FileNotFoundError:
            return
        run.offset += len(data)
        data = run.partial + data
        lines = data.split(b"\n")
        run.partial = b"" if final else lines.pop()
        texts = [line.decode("utf-8", "replace").rstrip("\r") for line in lines]
        if final and texts and texts[-1] == "":
            texts.pop()
        if texts:
            self.store.append_log(run.claim.job_id, run.claim.attempt, texts)

    def _log_now(self, claim: Claim, log_path: Path, lines: list[str]) -> None:
        """The worker's own lines, into the attempt's log file and the store's log tail at once (no pump follows)."""
        _append_lines(log_path, lines)
        self.store.append_log(claim.job_id, claim.attempt, lines)

    def _flush_extra(self, run: _Running) -> None:
        if run.extra:
            self._log_now(run.claim, run.log_path, run.extra)
            run.extra = []

    def _finalise(self, run: _Running) -> None:
        self._pump(run, final=True)
        claim, code = run.claim, run.popen.returncode
        cancel = run.cancel_since is not None or self.store.cancel_requested(claim.job_id, claim.lease)
        if cancel:
            if self.store.finish(claim.job_id, claim.lease, JobState.CANCELLED, message="cancelled"):
                run.extra.append("[worker] job cancelled")
        else:
            reason = describe_exit(code)
            if self.store.finish(claim.job_id, claim.lease, JobState.FAILED, error=reason,
                                 message=reason):
                run.extra.append(f"[worker] {reason}; job marked failed")
        self._flush_extra(run)

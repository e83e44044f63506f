"""Entry point of a job's own child process (`python -m backend.jobs.child ...`, started by the worker).

The child dies with its worker (PR_SET_PDEATHSIG on Linux, plus a watchdog thread everywhere), imports
the kind's run function (torch and friends are imported here only), runs one attempt and records its
outcome in the store under the attempt's lease. Its stdout and stderr are the job's log file; a crash
that kills the interpreter (segfault, OOM kill) is recorded by the worker, which sees the exit status.
"""

from __future__ import annotations

import argparse
import ctypes
import faulthandler
import json
import os
import select
import signal
import sys
import threading
import time
import traceback

__all__ = ["main"]

EXIT_OK, EXIT_FAILED, EXIT_CANCELLED, EXIT_ORPHAN = 0, 1, 2, 70


def _die_with_parent(parent_pid: int) -> None:
    """Make sure this process never outlives the worker that started it."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            pass

    def watchdog() -> None:
        while True:
            if os.getppid() != parent_pid:
                os._exit(EXIT_ORPHAN)
            time.sleep(0.5)

    if os.getppid() != parent_pid:  # the worker died before prctl took effect
        os._exit(EXIT_ORPHAN)
    threading.Thread(target=watchdog, name="parent-watchdog", daemon=True).start()


def _exit_if_gone(pid: int) -> None:
    """Exit (EXIT_ORPHAN) when process `pid` no longer exists."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        os._exit(EXIT_ORPHAN)
    except PermissionError:  # it exists, as another user's
        pass


def _die_with_worker(worker_pid: int) -> None:
    """A warm job's parent is the forkserver, which notices its worker's death and exits only after a while (its
    interpreter shuts down first): watch the worker itself, through a pidfd where Linux has one (the job exits the
    moment the worker does), else by polling."""
    try:
        fd = os.pidfd_open(worker_pid)
    except (AttributeError, OSError):  # no pidfd (old kernel, other OS), or the worker is already gone
        _exit_if_gone(worker_pid)
        fd = None

    def watch() -> None:
        if fd is not None:
            select.select([fd], [], [])  # readable once the process has exited
            os._exit(EXIT_ORPHAN)
        while True:
            _exit_if_gone(worker_pid)
            time.sleep(0.2)

    threading.Thread(target=watch, name="worker-watchdog", daemon=True).start()


def run_attempt(*, db: str, workspace: str, job_id: int, lease: str, attempt: int,
                data_roots: tuple[str, ...] = (), model_roots: tuple[str, ...] = (),
                out_roots: tuple[str, ...] = (), warm: bool = False) -> int:
    """Run one attempt of a claimed job and record its outcome (`warm`: this process is a fork of the worker's
    warm forkserver, which its first log line says).

    Returns:
        The process exit code: 0 succeeded, 1 failed, 2 cancelled.
    """
    from backend.jobs.context import Cancelled, JobContext, StoreReporter
    from backend.jobs.kinds import get_kind
    from backend.jobs.spec import JobState
    from backend.jobs.store import JobStore

    store = JobStore(db)
    status = store.get(job_id)
    start = "warm start: forked from the worker's forkserver" if warm else "cold start: a new interpreter"
    print(f"[job {job_id}] attempt {attempt} of kind {status.kind!r} in pid {os.getpid()} ({start})", flush=True)
    try:
        kind = get_kind(status.kind)
        config = kind.build_config(store.config(job_id))  # a row damaged since the claim fails here, loudly
        ctx = JobContext(job_id=job_id, attempt=attempt, workspace=workspace,
                         reporter=StoreReporter(store, job_id, lease), data_roots=data_roots,
                         model_roots=model_roots, out_roots=out_roots)
        result = kind.run_function()(config, ctx)
        if result is None:
            result = {}
        if not isinstance(result, dict):
            raise TypeError(f"run function of kind {status.kind!r} returned {type(result).__name__}, not a dict")
        json.dumps(result, allow_nan=False)
    except Cancelled as exc:
        print(f"[job {job_id}] cancelled: {exc}", flush=True)
        store.finish(job_id, lease, JobState.CANCELLED, message="cancelled")
        return EXIT_CANCELLED
    except BaseException as exc:  # noqa: BLE001 - every failure of the job becomes its recorded outcome
        traceback.print_exc()
        sys.stderr.flush()
        summary = f"{type(exc).__name__}: {exc}".strip()
        store.finish(job_id, lease, JobState.FAILED, error=summary[:2000], message=summary.splitlines()[0][:300])
        return EXIT_FAILED
    store.finish(job_id, lease, JobState.SUCCEEDED, result=result, message="succeeded")
    print(f"[job {job_id}] succeeded", flush=True)
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    """Parse the worker's arguments and run the attempt."""
    parser = argparse.ArgumentParser(prog="python -m backend.jobs.child", description=__doc__)
    parser.add_argument("--db", required=True)
    parser.add_argument("--workspace", required=True)
    parser.add_argument("--job", type=int, required=True)
    parser.add_argument("--lease", required=True)
    parser.add_argument("--attempt", type=int, required=True)
    parser.add_argument("--parent-pid", type=int, required=True)
    parser.add_argument("--data-root", action="append", default=[])
    parser.add_argument("--model-root", action="append", default=[])
    parser.add_argument("--out-root", action="append", default=[])
    parser.add_argument("--warm", action="store_true", help="forked from the worker's warm forkserver "
                        "(backend.jobs.warm), not a new interpreter")
    parser.add_argument("--worker-pid", type=int, default=None,
                        help="the worker's pid when it is not the parent (a warm start): the job exits with it")
    args = parser.parse_args(argv)
    _die_with_parent(args.parent_pid)
    if args.worker_pid is not None and args.worker_pid != args.parent_pid:
        _die_with_worker(args.worker_pid)
    faulthandler.enable(all_threads=True)
    return run_attempt(db=args.db, workspace=args.workspace, job_id=args.job, lease=args.lease,
                       attempt=args.attempt, data_roots=tuple(args.data_root),
                       model_roots=tuple(args.model_root), out_roots=tuple(args.out_root), warm=args.warm)


if __name__ == "__main__":
    sys.exit(main())

"""Workers a driver starts for its own jobs: N local worker processes, or one Ray worker loop in this process.

    pool = start_pool("local", workspace="sessions", workers=2, log=print)
    ... wait for the jobs, calling pool.check() every turn (replaces a dead local worker) ...
    pool.close()

Used by the experiment-suite driver (`backend.jobs.suite_driver`) and the sharded grasping evaluation
(`backend.grasping.sharded`). A killed local worker's job is re-queued by the store once its heartbeat expired
and picked up by a live (or the replacement) worker, which resumes it from its checkpoint.
"""

from __future__ import annotations

import threading
import time
from typing import Any, Callable, Iterable, Protocol

from backend.errors import ConfigError, JobError

__all__ = ["WorkerPool", "LocalPool", "RayPool", "start_pool", "serve_until_done"]


class WorkerPool(Protocol):
    """What a driver needs from its workers."""

    def check(self) -> None:
        """Called every turn: replace dead workers, or raise JobError when the pool cannot go on."""

    def close(self) -> None:
        """Stop the workers (running jobs are re-queued)."""


class LocalPool:
    """`workers` local worker processes (one job each at a time); a dead one is replaced."""

    def __init__(self, workspace: str, *, workers: int, heartbeat_timeout: float,
                 log: Callable[[str], None] = print, data_roots: tuple[str, ...] = (),
                 out_roots: tuple[str, ...] = ()) -> None:
        from backend.jobs.launcher import start_worker_process

        self._start = lambda: start_worker_process(workspace, concurrency=1, heartbeat_timeout=heartbeat_timeout,
                                                   poll_interval=min(0.2, heartbeat_timeout / 4),
                                                   data_roots=data_roots, out_roots=out_roots)
        self.log = log
        self.workers = [self._start() for _ in range(workers)]
        self.restarts = 0

    def check(self) -> None:
        """Replace every worker process that exited."""
        for i, w in enumerate(self.workers):
            if not w.alive:
                self.restarts += 1
                self.log(f"worker pid {w.pid} exited (code {w.popen.returncode}); starting a replacement "
                         "(its job is re-queued once its heartbeat expired)")
                self.workers[i] = self._start()

    def close(self) -> None:
        """Stop every worker (SIGTERM: running jobs are re-queued)."""
        for w in self.workers:
            w.stop()


class RayPool:
    """One worker loop with the Ray executor in a thread of this process, `workers` jobs at once."""

    def __init__(self, workspace: str, *, workers: int, heartbeat_timeout: float, ray_address: str | None = None,
                 log: Callable[[str], None] = print, data_roots: tuple[str, ...] = (),
                 out_roots: tuple[str, ...] = ()) -> None:
        from backend.jobs.worker import Worker, WorkerConfig

        roots = {"out_roots": tuple(map(str, out_roots)), **({"data_roots": tuple(map(str, data_roots))}
                                                              if data_roots else {})}
        self.worker = Worker(WorkerConfig(workspace=str(workspace), concurrency=workers,
                                          heartbeat_timeout=heartbeat_timeout,
                                          poll_interval=min(0.2, heartbeat_timeout / 4), executor="ray",
                                          ray_address=ray_address, **roots))
        self.error: BaseException | None = None

        def serve() -> None:
            try:
                self.worker.run()
            except BaseException as exc:  # noqa: BLE001 - re-raised by check() in the driver's thread
                self.error = exc

        self.thread = threading.Thread(target=serve, name="driver-ray-worker", daemon=True)
        self.thread.start()
        log(f"Ray worker {self.worker.id}: up to {workers} job(s) at once")

    def check(self) -> None:
        """Raise JobError when the worker loop died."""
        if self.error is not None or not self.thread.is_alive():
            raise JobError(f"the Ray worker loop stopped: {self.error!r}")

    def close(self) -> None:
        """Stop the loop (running tasks are cancelled and their jobs re-queued)."""
        self.worker.stop()
        self.thread.join(60)


def start_pool(executor: str, *, workspace: str, workers: int, heartbeat_timeout: float = 30.0,
               ray_address: str | None = None, log: Callable[[str], None] = print,
               data_roots: tuple[str, ...] = (), out_roots: tuple[str, ...] = ()) -> WorkerPool:
    """Start `workers` local worker processes ("local") or a Ray worker loop running `workers` jobs ("ray").

    `data_roots` / `out_roots` are the workers' roots (`--data-root` / `--out-root`): the folders the driver's jobs
    read datasets from and write their results into (empty data_roots: the worker's default)."""
    if executor == "local":
        if ray_address is not None:
            raise ConfigError("a Ray address needs --executor ray")
        return LocalPool(workspace, workers=workers, heartbeat_timeout=heartbeat_timeout, log=log,
                         data_roots=data_roots, out_roots=out_roots)
    if executor == "ray":
        return RayPool(workspace, workers=workers, heartbeat_timeout=heartbeat_timeout, ray_address=ray_address,
                       log=log, data_roots=data_roots, out_roots=out_roots)
    raise ConfigError(f"executor must be 'local' or 'ray', got {executor!r}")


def serve_until_done(queue, pool: WorkerPool, ids: Iterable[int], *, kind: str, on_done: Callable[[Any], None],
                     timeout_s: float | None, poll_interval: float, what: str,
                     on_round: Callable[[list], None] | None = None) -> None:
    """Keep `pool` serving until every job in `ids` is done (per round: one light query of the store, and the full
    status of each job that changed since the last).

    Args:
        queue: the `JobQueue` the jobs are in; kind: their job kind.
        on_done: called once with each job's status as it finishes (succeeded, failed or cancelled).
        timeout_s: raise `JobError` when jobs are still pending after this many seconds (None: wait for all).
        poll_interval: seconds between rounds; what: how the timeout message names the jobs.
        on_round: called after every round with the statuses of `ids` (e.g. to print progress).
    """
    wanted = set(ids)
    pending = set(wanted)
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    known: dict[int, Any] = {}  # id -> its last full status
    seen: dict[int, tuple] = {}  # id -> the version that status was read at
    while pending:
        pool.check()
        # a full status (its config decoded) is read again only for a job whose status changed: a suite of a few
        # hundred cells would otherwise decode every cell's config twice a second
        for job_id, version in queue.store.versions(pending).items():
            if seen.get(job_id) != version:
                seen[job_id] = version
                st = queue.status(job_id)
                if st.kind == kind:
                    known[job_id] = st
        statuses = [known[i] for i in sorted(known)]
        for st in statuses:
            if st.id in pending and st.done:
                pending.discard(st.id)
                on_done(st)
        if on_round is not None:
            on_round(statuses)
        if pending:
            if deadline is not None and time.monotonic() > deadline:
                raise JobError(f"{len(pending)} {what} still not done after {timeout_s:g} s (jobs "
                               f"{sorted(pending)[:10]}); run again to resume them")
            time.sleep(poll_interval)

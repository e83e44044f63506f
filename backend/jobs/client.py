"""`JobQueue`: the small facade the API, the CLI and the studio use to submit, watch and cancel jobs.

It only talks to the workspace's SQLite store, so it is cheap, never runs a job itself, and sees jobs of
every worker and executor alike. The module-level functions (`submit_job`, `job`, `jobs`, `cancel_job`,
`subscribe`) open a queue on a workspace for one call, for callers that hold no queue.
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

from backend.errors import ConfigError, JobError
from backend.jobs.kinds import JobKind, get_kind, kind_names
from backend.jobs.spec import JobSpec, JobState, JobStatus, Resources
from backend.jobs.store import JobStore, MetricPoint, WorkerInfo

__all__ = ["JobQueue", "Subscription", "submit_job", "job", "jobs", "cancel_job", "subscribe"]

DEFAULT_WORKSPACE = "sessions"


class Subscription:
    """A background thread that calls `callback(status)` whenever a job's status changes; `.close()` it."""

    def __init__(self, queue: JobQueue, job_id: int, callback: Callable[[JobStatus], None], *,
                 interval: float, close_queue: bool = False) -> None:
        self._stop = threading.Event()
        self.error: BaseException | None = None

        def loop() -> None:
            last = None
            try:
                while not self._stop.is_set():
                    status = queue.status(job_id)
                    if status != last:
                        last = status
                        callback(status)
                    if status.done:
                        return
                    self._stop.wait(interval)
            except BaseException as exc:  # noqa: BLE001 - kept for the owner to inspect
                self.error = exc
            finally:
                if close_queue:
                    queue.close()

        self._thread = threading.Thread(target=loop, name=f"job-{job_id}-subscription", daemon=True)
        self._thread.start()

    @property
    def active(self) -> bool:
        """True until the job finished, the subscription was closed or the callback raised."""
        return self._thread.is_alive()

    def close(self, *, timeout: float = 5.0) -> None:
        """Stop calling back (waits for the thread)."""
        self._stop.set()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout)


class JobQueue:
    """Submit, inspect and cancel the jobs of one workspace.

    Args:
        workspace: workspace root; its store is `<workspace>/jobs.sqlite3` (created when missing).
    """

    def __init__(self, workspace: str | os.PathLike[str] = DEFAULT_WORKSPACE) -> None:
        self.workspace = Path(workspace)
        self.store = JobStore.for_workspace(self.workspace)

    def close(self) -> None:
        """Close the store connection."""
        self.store.close()

    def __enter__(self) -> JobQueue:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def submit(self, kind: str, config: dict[str, Any] | None = None, *, priority: int = 0,
               resources: Resources | dict[str, Any] | None = None, max_attempts: int = 3) -> int:
        """Validate and queue a job.

        Args:
            kind: a registered kind (see `kinds()`), e.g. "sleep".
            config: the kind's config as a JSON dict (missing fields take their defaults).
            priority: higher runs first.
            resources: CPUs/GPUs one run reserves on Ray, e.g. {"num_gpus": 1}.
            max_attempts: runs allowed when workers die mid-job.

        Returns:
            The new job's id.

        Raises:
            ConfigError: unknown kind or invalid config (nothing is stored).
        """
        if config is None:
            config = {}
        if not isinstance(config, dict):
            raise ConfigError(f"the config of a {kind!r} job must be a JSON object, got {type(config).__name__} "
                              f"{json.dumps(config)[:80] if isinstance(config, (list, str, int, float)) else ''}")
        try:
            spec = JobSpec(kind=kind, config=dict(config), priority=priority,
                           resources=resources if resources is not None else Resources(), max_attempts=max_attempts)
        except ValueError as exc:
            raise ConfigError(f"invalid job spec: {exc}") from None
        return self.store.submit(spec)

    def status(self, job_id: int) -> JobStatus:
        """Current status of one job (JobError when unknown)."""
        return self.store.get(job_id)

    def list(self, *, states: Iterable[JobState | str] | None = None, kind: str | None = None,
             limit: int | None = None) -> list[JobStatus]:
        """Jobs, newest first."""
        return self.store.list(states=states, kind=kind, limit=limit)

    def cancel(self, job_id: int) -> JobStatus:
        """Cancel a job (queued: at once; running: its worker stops it within seconds)."""
        return self.store.cancel(job_id)

    def metrics(self, job_id: int, *, name: str | None = None, after: int = 0) -> list[MetricPoint]:
        """Metric points of a job newer than seq `after` (poll with the last seq seen for a live curve)."""
        return self.store.metrics(job_id, name=name, after=after)

    def log_tail(self, job_id: int, *, lines: int = 200) -> list[str]:
        """The last lines of a job's log (its stdout/stderr, ctx.log lines and the worker's notes)."""
        return self.store.log_tail(job_id, lines=lines)

    def workers(self, *, alive_within: float = 30.0) -> list[WorkerInfo]:
        """Workers serving this workspace now (empty: submitted jobs will wait)."""
        return self.store.workers(alive_within=alive_within)

    def kinds(self) -> list[JobKind]:
        """The registered job kinds."""
        return [get_kind(name) for name in kind_names()]

    def watch(self, job_id: int, *, interval: float = 0.5, timeout: float | None = None) -> Iterator[JobStatus]:
        """Yield the job's status each time it changes, until it is done (or `timeout` s passed)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        last = None
        while True:
            status = self.status(job_id)
            if status != last:
                last = status
                yield status
            if status.done or (deadline is not None and time.monotonic() >= deadline):
                return
            time.sleep(interval)

    def wait(self, job_id: int, *, timeout: float | None = None, interval: float = 0.1) -> JobStatus:
        """Block until the job is done and return its final status.

        Raises:
            JobError: still not done after `timeout` s.
        """
        status = self.status(job_id)
        for status in self.watch(job_id, interval=interval, timeout=timeout):
            pass
        if not status.done:
            raise JobError(f"job {job_id} is still {status.state.value} after {timeout:g} s "
                           f"({status.message}); is a worker running? `python -m backend.jobs.worker` starts one")
        return status

    def subscribe(self, job_id: int, callback: Callable[[JobStatus], None], *,
                  interval: float = 0.5, _close_queue: bool = False) -> Subscription:
        """Call `callback(status)` from a background thread on every change of the job, until it is done."""
        self.status(job_id)  # unknown id: fail here, not in the thread
        return Subscription(self, job_id, callback, interval=interval, close_queue=_close_queue)

    def start_worker(self, *, concurrency: int = 1, **options: Any) -> Any:
        """Start a worker subprocess on this workspace (see `launcher.start_worker_process`)."""
        from backend.jobs.launcher import start_worker_process

        return start_worker_process(self.workspace, concurrency=concurrency, **options)


def submit_job(kind: str, config: dict[str, Any] | None = None, *, priority: int = 0,
               workspace: str | os.PathLike[str] = DEFAULT_WORKSPACE, **options: Any) -> int:
    """Validate and queue a job in `workspace`; returns its id (see `JobQueue.submit`)."""
    with JobQueue(workspace) as queue:
        return queue.submit(kind, config, priority=priority, **options)


def job(job_id: int, *, workspace: str | os.PathLike[str] = DEFAULT_WORKSPACE) -> JobStatus:
    """Status of one job of `workspace`."""
    with JobQueue(workspace) as queue:
        return queue.status(job_id)


def jobs(*, workspace: str | os.PathLike[str] = DEFAULT_WORKSPACE, states: Iterable[JobState | str] | None = None,
         kind: str | None = None, limit: int | None = None) -> list[JobStatus]:
    """Jobs of `workspace`, newest first."""
    with JobQueue(workspace) as queue:
        return queue.list(states=states, kind=kind, limit=limit)


def cancel_job(job_id: int, *, workspace: str | os.PathLike[str] = DEFAULT_WORKSPACE) -> JobStatus:
    """Cancel a job of `workspace`."""
    with JobQueue(workspace) as queue:
        return queue.cancel(job_id)


def subscribe(job_id: int, callback: Callable[[JobStatus], None], *,
              workspace: str | os.PathLike[str] = DEFAULT_WORKSPACE, interval: float = 0.5) -> Subscription:
    """Call `callback(status)` on every change of a job of `workspace` (keeps its own queue open)."""
    queue = JobQueue(workspace)
    try:
        return queue.subscribe(job_id, callback, interval=interval, _close_queue=True)
    except BaseException:
        queue.close()
        raise

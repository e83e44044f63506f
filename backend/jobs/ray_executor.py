"""Ray executor: the same job kinds run as Ray tasks; their reports are mirrored into the same store.

    python -m backend.jobs.worker --workspace sessions --executor ray --ray-address auto

Each claimed attempt becomes one Ray task reserving the job's `resources` (num_cpus, num_gpus,
memory_gb). Inside the task a `JobContext` reports to a small relay actor; the worker (the Ray driver)
drains the relay every loop turn and writes progress, metrics, log lines and artifacts into the SQLite
store under the attempt's lease, so the studio sees Ray jobs exactly like local ones. Cancel is
cooperative through the relay, then `ray.cancel(force=True)` after the grace time. Tasks belong to the
driver: when the worker dies, Ray ends them, and the jobs are re-queued after their heartbeat expired.

Ray is an optional extra (`pip install 'repsam-studio[ray]'`). On a multi-node cluster the workspace
must be on a filesystem mounted at the same path on every node, and the project installed there.
"""

from __future__ import annotations

import io
import os
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import backend
from backend.errors import JobError
from backend.jobs.context import Cancelled, JobContext
from backend.jobs.spec import JobState
from backend.jobs.store import Claim, JobStore

__all__ = ["RayExecutor", "import_ray"]

_PROJECT_ROOT = str(Path(backend.__file__).resolve().parent.parent)


def import_ray() -> Any:
    """Import ray (with the settings this project needs) or raise JobError saying how to install it."""
    os.environ.setdefault("RAY_ENABLE_UV_RUN_RUNTIME_ENV", "0")
    try:
        import ray
    except ImportError as exc:
        raise JobError(f"the Ray executor needs the optional 'ray' extra ({exc}); install it with "
                       f"pip install 'repsam-studio[ray]' or use --executor local") from None
    return ray


class _Relay:
    """Actor between Ray tasks and the driver: buffers reports, holds cancel flags."""

    def __init__(self) -> None:
        self.events: list[tuple] = []
        self.cancelled: set[int] = set()

    def push(self, job_id: int, event: str, *payload: Any) -> bool:
        self.events.append((job_id, event, payload))
        return job_id in self.cancelled

    def should_stop(self, job_id: int) -> bool:
        return job_id in self.cancelled

    def cancel(self, job_id: int) -> None:
        self.cancelled.add(job_id)

    def drain(self) -> list[tuple]:
        events, self.events = self.events, []
        return events


class _RelayReporter:
    """Reporter used inside a Ray task (see backend.jobs.context.Reporter)."""

    def __init__(self, ray: Any, relay: Any, job_id: int) -> None:
        self._ray, self._relay, self._job_id = ray, relay, job_id

    def progress(self, fraction: float, step: int | None, message: str) -> bool:
        return self._ray.get(self._relay.push.remote(self._job_id, "progress", fraction, step, message))

    def metric(self, name: str, value: float, step: int) -> None:
        self._relay.push.remote(self._job_id, "metric", name, value, step)

    def log(self, text: str) -> None:
        self._relay.push.remote(self._job_id, "log", text)

    def artifact(self, relpath: str) -> None:
        self._ray.get(self._relay.push.remote(self._job_id, "artifact", relpath))

    def should_stop(self) -> bool:
        return self._ray.get(self._relay.should_stop.remote(self._job_id))


class _LineForwarder(io.TextIOBase):
    """stdout/stderr replacement inside a task: forwards whole lines to the job's log."""

    def __init__(self, reporter: _RelayReporter) -> None:
        self._reporter, self._buffer = reporter, ""

    def write(self, text: str) -> int:
        self._buffer += text
        *lines, self._buffer = self._buffer.split("\n")
        for line in lines:
            self._reporter.log(line)
        return len(text)

    def flush(self) -> None:
        if self._buffer:
            self._reporter.log(self._buffer)
            self._buffer = ""


def _run_task(relay: Any, job_id: int, attempt: int, kind_name: str, config: dict, workspace: str,
              roots: tuple[tuple[str, ...], ...] = ((), (), ())) -> dict:
    """Body of the Ray task: one attempt of a job, reporting through the relay."""
    import contextlib

    import ray

    from backend.jobs.kinds import get_kind

    reporter = _RelayReporter(ray, relay, job_id)
    out = _LineForwarder(reporter)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
            print(f"[job {job_id}] attempt {attempt} of kind {kind_name!r} on Ray node "
                  f"{ray.get_runtime_context().get_node_id()[:12]} pid {os.getpid()}")
            try:
                kind = get_kind(kind_name)
                ctx = JobContext(job_id=job_id, attempt=attempt, workspace=workspace, reporter=reporter,
                                 data_roots=roots[0], model_roots=roots[1], out_roots=roots[2])
                result = kind.run_function()(kind.build_config(config), ctx)
                result = {} if result is None else result
                if not isinstance(result, dict):
                    raise TypeError(f"run function of kind {kind_name!r} returned {type(result).__name__}, not a dict")
                return {"state": JobState.SUCCEEDED.value, "result": result}
            except Cancelled:
                return {"state": JobState.CANCELLED.value}
            except Exception as exc:  # noqa: BLE001 - every failure of the job becomes its recorded outcome
                traceback.print_exc()
                return {"state": JobState.FAILED.value, "error": f"{type(exc).__name__}: {exc}"[:2000]}
    finally:
        out.flush()
        ray.get(relay.should_stop.remote(job_id))  # barrier: every report of this task reached the relay


@dataclass
class _Task:
    claim: Claim
    ref: Any
    cancel_since: float | None = None
    forced: bool = False


class RayExecutor:
    """Runs claimed jobs as Ray tasks and mirrors their reports into the store.

    Args:
        store: the worker's store handle.
        workspace: the workspace root (must be visible at the same path on every Ray node).
        address: Ray cluster address; None starts (or reuses, when already initialised here) a local Ray.
        cancel_grace_s: seconds a cancelled task may take to stop before `ray.cancel(force=True)`.
        data_roots, model_roots, out_roots: the worker's roots, handed to every task's `JobContext`.
    """

    name = "ray"

    def __init__(self, store: JobStore, workspace: Path, *, address: str | None = None,
                 cancel_grace_s: float = 3.0, data_roots: tuple[str, ...] = (),
                 model_roots: tuple[str, ...] = (), out_roots: tuple[str, ...] = ()) -> None:
        self.ray = ray = import_ray()
        self._roots = (tuple(data_roots), tuple(model_roots), tuple(out_roots))
        self.store = store
        self.workspace = str(Path(workspace).resolve())
        self.cancel_grace_s = cancel_grace_s
        self._owns_ray = not ray.is_initialized()
        if self._owns_ray:
            try:
                ray.init(address=address, include_dashboard=False, log_to_driver=False,
                         runtime_env={"env_vars": {"PYTHONPATH": _PROJECT_ROOT, "RAY_ENABLE_UV_RUN_RUNTIME_ENV": "0"}})
            except (ConnectionError, RuntimeError, ValueError) as exc:
                raise JobError(f"cannot connect to the Ray cluster at {address!r} ({exc}); check --ray-address "
                               f"or start one with `ray start --head`") from exc
        self._relay = ray.remote(num_cpus=0)(_Relay).remote()
        self._remote = ray.remote(max_retries=0)(_run_task)
        self._tasks: dict[int, _Task] = {}

    def running(self) -> list[Claim]:
        """Claims of the attempts currently running (or waiting for resources) on Ray."""
        return [t.claim for t in self._tasks.values()]

    def start(self, claim: Claim) -> None:
        """Submit one claimed attempt as a Ray task with the job's resources."""
        res = claim.resources
        options: dict[str, Any] = {"num_cpus": res.num_cpus, "num_gpus": res.num_gpus}
        if res.memory_gb is not None:
            options["memory"] = int(res.memory_gb * 2**30)
        ref = self._remote.options(**options).remote(self._relay, claim.job_id, claim.attempt, claim.kind,
                                                     claim.config, self.workspace, self._roots)
        self._tasks[claim.job_id] = _Task(claim, ref)
        self.store.append_log(claim.job_id, claim.attempt,
                              [f"[worker] submitted to Ray with {options} (attempt {claim.attempt})"])

    def cancel(self, job_id: int) -> None:
        """Ask a task to stop (its next ctx.progress raises Cancelled); forced after the grace time."""
        task = self._tasks.get(job_id)
        if task is not None and task.cancel_since is None:
            task.cancel_since = time.monotonic()
            self._relay.cancel.remote(job_id)

    def kill(self, job_id: int, *, reason: str) -> None:
        """Force-cancel a task whose lease was lost and forget it."""
        task = self._tasks.pop(job_id, None)
        if task is not None:
            self.store.append_log(job_id, task.claim.attempt, [f"[worker] {reason}"])
            self.ray.cancel(task.ref, force=True)

    def poll(self) -> list[int]:
        """Mirror relayed reports into the store, enforce cancel deadlines, finalise finished tasks."""
        self._mirror(self.ray.get(self._relay.drain.remote()))
        ended: list[int] = []
        if not self._tasks:
            return ended
        refs = [t.ref for t in self._tasks.values()]
        ready, _ = self.ray.wait(refs, num_returns=len(refs), timeout=0)
        ready_set = set(ready)
        if ready:
            self._mirror(self.ray.get(self._relay.drain.remote()))  # reports sent just before the end
        now = time.monotonic()
        for job_id, task in list(self._tasks.items()):
            if task.ref not in ready_set:
                if task.cancel_since is not None and now - task.cancel_since > self.cancel_grace_s and not task.forced:
                    self.ray.cancel(task.ref, force=True)
                    task.forced = True
                continue
            self._finalise(task)
            del self._tasks[job_id]
            ended.append(job_id)
        return ended

    def shutdown(self) -> None:
        """Cancel every task, put its job back in the queue, and stop Ray when this executor started it."""
        for task in self._tasks.values():
            self.ray.cancel(task.ref, force=True)
            self.store.append_log(task.claim.job_id, task.claim.attempt, ["[worker] worker stopped; job re-queued"])
            self.store.requeue(task.claim.job_id, task.claim.lease, reason="re-queued: its worker stopped")
        self._tasks.clear()
        if self._owns_ray:
            self.ray.shutdown()

    # ---- internals -------------------------------------------------------------------------------

    def _mirror(self, events: list[tuple]) -> None:
        logs: dict[int, list[str]] = {}
        for job_id, event, payload in events:
            task = self._tasks.get(job_id)
            if task is None:
                continue
            lease = task.claim.lease
            if event == "progress":
                fraction, step, message = payload
                self.store.report_progress(job_id, lease, fraction, step=step, message=message)
            elif event == "metric":
                name, value, step = payload
                self.store.add_metrics(job_id, lease, [(name, value, step)])
            elif event == "log":
                logs.setdefault(job_id, []).extend(str(payload[0]).splitlines() or [""])
            elif event == "artifact":
                self.store.add_artifact(job_id, lease, payload[0])
        for job_id, lines in logs.items():
            self.store.append_log(job_id, self._tasks[job_id].claim.attempt, lines)

    def _finalise(self, task: _Task) -> None:
        claim = task.claim
        try:
            outcome = self.ray.get(task.ref)
        except Exception as exc:  # noqa: BLE001 - task cancelled, worker crashed, ...
            cancelled = task.cancel_since is not None
            reason = "cancelled" if cancelled else f"Ray task failed: {type(exc).__name__}: {exc}"[:2000]
            self.store.append_log(claim.job_id, claim.attempt, [f"[worker] {reason}"])
            self.store.finish(claim.job_id, claim.lease, JobState.CANCELLED if cancelled else JobState.FAILED,
                              error=None if cancelled else reason, message=reason.splitlines()[0][:300])
            return
        state = JobState(outcome["state"])
        if state is JobState.SUCCEEDED:
            self.store.finish(claim.job_id, claim.lease, state, result=outcome["result"], message="succeeded")
        elif state is JobState.CANCELLED:
            self.store.finish(claim.job_id, claim.lease, state, message="cancelled")
        else:
            self.store.finish(claim.job_id, claim.lease, state, error=outcome["error"],
                              message=outcome["error"].splitlines()[0][:300])

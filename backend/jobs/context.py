"""What a job's run function sees of the queue: `JobContext` (progress, metrics, log, folders, cancel).

A run function ``run(config, ctx) -> dict`` reports through `ctx`; where the reports go depends on the
executor (straight into the SQLite store for the local worker, through a relay actor for Ray), which the
run function never needs to know. `ctx.progress` raises `Cancelled` once cancel was requested, so a
job that reports progress regularly stops cleanly; long steps without progress calls may poll
`ctx.cancelled()`.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Protocol

from backend.errors import Cancelled, JobError
from backend.paths import check_name, resolve_inside

__all__ = ["JobContext", "Cancelled", "Reporter", "StoreReporter", "job_dirs"]


class Reporter(Protocol):
    """Where a context sends its reports (one implementation per executor)."""

    def progress(self, fraction: float, step: int | None, message: str) -> bool:
        """Record progress; return True when the job must stop (cancel requested or lease lost)."""

    def metric(self, name: str, value: float, step: int) -> None:
        """Append one point to a metric stream."""

    def log(self, text: str) -> None:
        """Append text to the job's log."""

    def artifact(self, relpath: str) -> None:
        """Record a produced file (relative to the workspace)."""

    def should_stop(self) -> bool:
        """True when the job must stop (cancel requested or lease lost)."""


def job_dirs(workspace: str | os.PathLike[str], job_id: int) -> tuple[Path, Path]:
    """(run_dir, checkpoint_dir) of a job: `<workspace>/runs/job-<id>/` and its `checkpoint/`.

    Both are stable across retries of the job.
    """
    run_dir = Path(workspace) / "runs" / f"job-{int(job_id):06d}"
    return run_dir, run_dir / "checkpoint"


class JobContext:
    """Handle a run function uses to report and to find its folders.

    Attributes:
        job_id: the job's id in the store.
        attempt: 1 on the first run, 2 after one retry, ...
        workspace: the workspace root.
        run_dir: the job's output folder (stable across retries).
        checkpoint_dir: folder for resumable state (stable across retries; empty on a first run).
        data_roots: the worker's data roots (its `--data-root`): datasets a job reads lie under one of them.
        model_roots: further folders the worker lets jobs read models from (its `--model-root`), besides the
            workspace and the adapters shipped with the repository.
        out_roots: further folders the worker lets jobs write into (its `--out-root`), besides the workspace.

    A job config never carries a root: what a job may read and write is the worker's configuration.
    """

    def __init__(self, *, job_id: int, attempt: int, workspace: str | os.PathLike[str], reporter: Reporter,
                 cancel_poll_s: float = 0.25, data_roots: tuple[str | os.PathLike[str], ...] = (),
                 model_roots: tuple[str | os.PathLike[str], ...] = (),
                 out_roots: tuple[str | os.PathLike[str], ...] = ()) -> None:
        self.job_id = int(job_id)
        self.attempt = int(attempt)
        self.workspace = Path(workspace).resolve()
        self.data_roots = tuple(Path(r).resolve() for r in data_roots)
        self.model_roots = tuple(Path(r).resolve() for r in model_roots)
        self.out_roots = tuple(Path(r).resolve() for r in out_roots)
        self.run_dir, self.checkpoint_dir = job_dirs(self.workspace, self.job_id)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.checkpoint_dir.mkdir(parents=True, exist_ok=True)
        self._reporter = reporter
        self._cancel_poll_s = cancel_poll_s
        self._last_poll = 0.0
        self._stop = False

    def dataset_path(self, path: str, *, what: str = "dataset", with_workspace: bool = False) -> Path:
        """A dataset path of the config, resolved under the worker's data roots.

        A relative path is taken under the first data root; failing that, relative to the worker's folder (so
        `datasets/synth/bin` works from the repository root), but only where that lands inside a root too.

        Args:
            path: as the config holds it.
            what: how errors name it.
            with_workspace: also allow the workspace (exported annotation sessions live there).

        Raises:
            PathOutsideRootError: it resolves outside every allowed root (or the worker has none).
        """
        roots = [*self.data_roots, *((self.workspace,) if with_workspace else ())]
        p = Path(path)
        if roots and not p.is_absolute() and not p.expanduser().is_absolute() and not (roots[0] / p).exists():
            here = p.resolve()  # relative to the worker's folder
            if any(here == r or r in here.parents for r in roots):
                return here
        return resolve_inside(path, roots, what=what)

    def output_path(self, folder: str, name: str, suffix: str = "") -> Path:
        """`<workspace>/<folder>/<name><suffix>`, the one way a job names what it writes outside its run_dir.

        `name` must be a plain name (`backend.paths.check_name`) and the result must resolve inside the
        workspace (a symlinked folder cannot lead out), checked before anything is written.

        Raises:
            ConfigError: `name` is not a plain name. PathOutsideRootError: the path resolves outside.
        """
        check_name(name, field="job output name", allow_empty=False)
        return resolve_inside(self.workspace / folder / f"{name}{suffix}", [self.workspace], what="job output")

    def out_dir(self, path: str) -> Path:
        """A config's output folder (an experiment suite's or a grasping shard's `out`), required to resolve
        inside the workspace or one of the worker's out roots before anything is written there.

        Raises:
            PathOutsideRootError: naming the folder and the allowed roots (start the worker with --out-root).
        """
        return resolve_inside(path, [self.workspace, *self.out_roots], what="output folder")

    def progress(self, fraction: float, *, step: int | None = None, message: str = "") -> None:
        """Report the fraction done (0..1) of this attempt, optionally the step and a short message.

        Raises:
            Cancelled: cancel was requested (or this attempt was taken away from its worker).
        """
        if not 0.0 <= float(fraction) <= 1.0:
            raise ValueError(f"fraction must be in [0, 1], got {fraction!r}")
        self._stop = self._reporter.progress(float(fraction), step, str(message)) or self._stop
        self._last_poll = time.monotonic()
        self.raise_if_cancelled()

    def metric(self, name: str, value: float, *, step: int) -> None:
        """Append `value` at `step` to the metric stream `name` (e.g. "loss"), for a live curve."""
        self._reporter.metric(str(name), float(value), int(step))

    def log(self, text: str) -> None:
        """Append a line (or several) to the job's log. stdout/stderr of the job are captured too."""
        self._reporter.log(str(text))

    def add_artifact(self, path: str | os.PathLike[str]) -> str:
        """Record a file the job produced; it must exist and lie inside the workspace.

        Args:
            path: absolute, or relative to `ctx.run_dir`.

        Returns:
            The path as stored, relative to the workspace.
        """
        resolved = Path(path)
        if not resolved.is_absolute():
            resolved = self.run_dir / resolved
        resolved = resolved.resolve()
        try:
            rel = resolved.relative_to(self.workspace)
        except ValueError:
            raise JobError(f"artifact {path} lies outside the workspace {self.workspace}; write it under "
                           f"ctx.run_dir") from None
        if not resolved.exists():
            raise JobError(f"artifact {resolved} does not exist; write the file before calling add_artifact")
        self._reporter.artifact(rel.as_posix())
        return rel.as_posix()

    def cancelled(self) -> bool:
        """True once cancel was requested (polls the queue at most every `cancel_poll_s` seconds)."""
        if not self._stop and time.monotonic() - self._last_poll >= self._cancel_poll_s:
            self._last_poll = time.monotonic()
            self._stop = self._reporter.should_stop()
        return self._stop

    def raise_if_cancelled(self) -> None:
        """Raise `Cancelled` when cancel was requested."""
        if self._stop or self.cancelled():
            raise Cancelled(f"job {self.job_id} was cancelled")


class StoreReporter:
    """Reporter of the local executor: writes straight into the workspace's SQLite store.

    Log text goes to stdout, which the worker captures (with everything else the child prints) into the
    job's log file and the store's log tail, so the order of lines is kept.
    """

    def __init__(self, store: object, job_id: int, lease: str) -> None:
        self._store = store
        self._job_id = job_id
        self._lease = lease

    def progress(self, fraction: float, step: int | None, message: str) -> bool:
        alive, cancel = self._store.report_progress(self._job_id, self._lease, fraction, step=step, message=message)
        return (not alive) or cancel

    def metric(self, name: str, value: float, step: int) -> None:
        self._store.add_metrics(self._job_id, self._lease, [(name, value, step)])

    def log(self, text: str) -> None:
        print(text, file=sys.stdout, flush=True)

    def artifact(self, relpath: str) -> None:
        self._store.add_artifact(self._job_id, self._lease, relpath)

    def should_stop(self) -> bool:
        return self._store.cancel_requested(self._job_id, self._lease)

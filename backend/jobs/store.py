"""The job store: one SQLite database (WAL mode) per workspace, the single source of truth about jobs.

Every process that touches jobs (UI, CLI, workers, each job's child process, the Ray driver) opens its
own `JobStore` on the same file. Claims are atomic (`BEGIN IMMEDIATE`), and every write made on behalf
of a running attempt is fenced by that attempt's *lease* token: once a job was re-queued or cancelled,
a stale process can no longer change it, so a job is never recorded as run twice.

The connection, its write transactions and the schema upgrades are `backend.jobs.db.Database`'s; a database
written by a newer version is refused with a clear error instead of being damaged.
"""

from __future__ import annotations

import json
import os
import sqlite3
import time
import uuid
from pathlib import Path
from typing import Any, Iterable, Sequence

from backend.errors import ConfigError, JobError
from backend.jobs.db import Database
from backend.jobs.kinds import validate_config
from backend.jobs.schema import MIGRATIONS, SCHEMA_VERSION
from backend.jobs.spec import Claim, JobSpec, JobState, JobStatus, MetricPoint, Resources, WorkerInfo

__all__ = ["JobStore", "Claim", "MetricPoint", "WorkerInfo", "MIGRATIONS", "SCHEMA_VERSION", "DEFAULT_DB_NAME"]

DEFAULT_DB_NAME = "jobs.sqlite3"
LOG_KEEP_LINES = 2000  # log lines kept per job in the store (the full log stays in the run folder)
LOG_LINE_CHARS = 4000  # longer lines are cut

class JobStore:
    """Handle on one workspace's job database (safe to share between threads of one process).

    Args:
        path: the SQLite file (created with its folder if missing).
        timeout: seconds a write waits for another process's lock before failing.
    """

    def __init__(self, path: str | os.PathLike[str], *, timeout: float = 30.0) -> None:
        self._database = Database(path, timeout=timeout)
        self.path = self._database.path
        self._write = self._database.write
        self._query = self._database.query

    # ---- lifecycle -------------------------------------------------------------------------------

    @classmethod
    def for_workspace(cls, workspace: str | os.PathLike[str], **kwargs: Any) -> JobStore:
        """Open `<workspace>/jobs.sqlite3`."""
        return cls(Path(workspace) / DEFAULT_DB_NAME, **kwargs)

    def close(self) -> None:
        """Close the connection (the handle is unusable afterwards)."""
        self._database.close()

    def __enter__(self) -> JobStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def schema_version(self) -> int:
        """The database's `PRAGMA user_version`."""
        return self._database.schema_version()

    # ---- submitting and reading ------------------------------------------------------------------

    def submit(self, spec: JobSpec) -> int:
        """Validate `spec.config` against its kind and queue the job.

        Returns:
            The new job's id.

        Raises:
            ConfigError: unknown kind or invalid config (nothing is stored).
        """
        config = validate_config(spec.kind, spec.config)
        now = time.time()
        with self._write() as db:
            cur = db.execute(
                "INSERT INTO jobs (kind, config, priority, resources, max_attempts, state, created, updated)"
                " VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (spec.kind, json.dumps(config), spec.priority, json.dumps(spec.resources.to_dict()),
                 spec.max_attempts, JobState.QUEUED.value, now, now),
            )
            return int(cur.lastrowid)

    def get(self, job_id: int) -> JobStatus:
        """The job's current status; an unknown id raises JobError."""
        rows = self._query("SELECT * FROM jobs WHERE id = ?", (int(job_id),))
        if not rows:
            raise JobError(f"no job {job_id} in {self.path}; `python -m backend.jobs list` shows the jobs there")
        return self._status(rows[0])

    def config(self, job_id: int) -> dict[str, Any]:
        """The stored config of a job, as submitted (what its attempt runs with).

        Raises:
            JobError: unknown id, or a damaged row (the message names the job and what to do).
        """
        rows = self._query("SELECT id, config, resources FROM jobs WHERE id = ?", (int(job_id),))
        if not rows:
            raise JobError(f"no job {job_id} in {self.path}")
        config, _, problem = _decode_row(rows[0])
        if problem is not None or config is None:
            raise JobError(problem or f"job {job_id} has no config")
        return config

    def list(self, *, states: Iterable[JobState | str] | None = None, kind: str | None = None,
             limit: int | None = None) -> list[JobStatus]:
        """Jobs, newest first, optionally filtered by state(s) and kind."""
        where, params = [], []
        if states is not None:
            states = [s.value if isinstance(s, JobState) else s for s in states]
            try:
                values = [JobState(s).value for s in states]
            except ValueError:
                raise ConfigError(f"unknown job state in {list(states)}; states are "
                                  f"{[s.value for s in JobState]}") from None
            where.append(f"state IN ({','.join('?' * len(values))})")
            params += values
        if kind is not None:
            where.append("kind = ?")
            params.append(kind)
        sql = "SELECT * FROM jobs" + (f" WHERE {' AND '.join(where)}" if where else "") + " ORDER BY id DESC"
        if limit is not None:
            sql += f" LIMIT {int(limit)}"
        return [self._status(row) for row in self._query(sql, params)]

    def versions(self, ids: Iterable[int]) -> dict[int, tuple[Any, ...]]:
        """{job id: a tuple that changes whenever its status does} for the jobs of `ids` that exist (one query; no
        config is decoded): a poller refreshes a job's full status (`get`) only when its tuple changed."""
        ids = [int(i) for i in ids]
        out: dict[int, tuple[Any, ...]] = {}
        for k in range(0, len(ids), 500):  # SQLite's bound-parameter limit
            chunk = ids[k:k + 500]
            for r in self._query(
                    "SELECT id, state, progress, step, attempts, message, error, heartbeat, started, finished, "
                    "worker_id, cancel_requested, "
                    "(SELECT COUNT(*) FROM job_artifacts a WHERE a.job_id = jobs.id) AS n_artifacts "
                    f"FROM jobs WHERE id IN ({','.join('?' * len(chunk))})", chunk):
                out[r["id"]] = tuple(r)
        return out

    def _status(self, row: sqlite3.Row) -> JobStatus:
        artifacts = [r["path"] for r in self._query(
            "SELECT path FROM job_artifacts WHERE job_id = ? ORDER BY t, path", (row["id"],))]
        config, resources, problem = _decode_row(row)
        result = _json_or_none(row["result"])
        error = row["error"] or problem
        return JobStatus(
            id=row["id"], kind=row["kind"], state=JobState(row["state"]), progress=float(row["progress"]),
            message=row["message"], created=row["created"], started=row["started"], finished=row["finished"],
            artifacts=tuple(artifacts), step=row["step"], priority=row["priority"], attempts=row["attempts"],
            max_attempts=row["max_attempts"], worker=row["worker_id"], heartbeat=row["heartbeat"],
            cancel_requested=bool(row["cancel_requested"]),
            result=result if isinstance(result, dict) else None, error=error,
            config=config if config is not None else {}, resources=resources,
        )

    def pid(self, job_id: int) -> int | None:
        """OS pid of the process running the job's current attempt (None when not running locally)."""
        rows = self._query("SELECT pid FROM jobs WHERE id = ? AND state = 'running'", (int(job_id),))
        return rows[0]["pid"] if rows else None

    def metrics(self, job_id: int, *, name: str | None = None, after: int = 0) -> list[MetricPoint]:
        """The job's metric points with seq > `after`, oldest first (all names unless `name` is given)."""
        sql = "SELECT * FROM job_metrics WHERE job_id = ? AND seq > ?"
        params: list[Any] = [int(job_id), int(after)]
        if name is not None:
            sql += " AND name = ?"
            params.append(name)
        return [MetricPoint(r["seq"], r["name"], r["step"], r["value"], r["t"], r["attempt"])
                for r in self._query(sql + " ORDER BY seq", params)]

    def log_tail(self, job_id: int, *, lines: int = 200) -> list[str]:
        """The last `lines` lines of the job's log (all attempts, oldest first)."""
        rows = self._query("SELECT line FROM job_logs WHERE job_id = ? ORDER BY seq DESC LIMIT ?",
                           (int(job_id), int(lines)))
        return [r["line"] for r in reversed(rows)]

    # ---- control ---------------------------------------------------------------------------------

    def cancel(self, job_id: int) -> JobStatus:
        """Cancel a job: a queued one at once, a running one by flagging it for its worker to stop.

        A finished job is left as it is. Returns the status after the request.
        """
        now = time.time()
        with self._write() as db:
            row = db.execute("SELECT state FROM jobs WHERE id = ?", (int(job_id),)).fetchone()
            if row is None:
                raise JobError(f"no job {job_id} in {self.path}; `python -m backend.jobs list` shows the jobs there")
            if row["state"] == JobState.QUEUED.value:
                db.execute("UPDATE jobs SET state = 'cancelled', finished = ?, updated = ?, message = ?,"
                           " lease = NULL WHERE id = ?", (now, now, "cancelled before it started", int(job_id)))
            elif row["state"] == JobState.RUNNING.value:
                db.execute("UPDATE jobs SET cancel_requested = 1, updated = ? WHERE id = ?", (now, int(job_id)))
        return self.get(job_id)

    # ---- the worker's side -----------------------------------------------------------------------

    def claim(self, worker_id: str, *, kinds: Iterable[str] | None = None) -> Claim | None:
        """Atomically take the most urgent queued job (highest priority, then oldest), or None."""
        kind_list = list(kinds) if kinds is not None else None
        sql = "SELECT id, kind, config, resources, attempts FROM jobs WHERE state = 'queued'"
        params: list[Any] = []
        if kind_list is not None:
            sql += f" AND kind IN ({','.join('?' * len(kind_list))})"
            params += kind_list
        sql += " ORDER BY priority DESC, id LIMIT 1"
        if not self._query(sql, params):  # nothing queued: skip taking the write lock
            return None
        lease = uuid.uuid4().hex
        now = time.time()
        with self._write() as db:
            while True:
                row = db.execute(sql, params).fetchone()
                if row is None:
                    return None
                config, resources, problem = _decode_row(row)
                if problem is None:
                    break
                # a damaged row fails on its own, with the reason; the queue goes on with the next job
                db.execute("UPDATE jobs SET state = 'failed', error = ?, message = ?, finished = ?, updated = ?"
                           " WHERE id = ? AND state = 'queued'", (problem, problem[:300], now, now, row["id"]))
            attempt = row["attempts"] + 1
            cur = db.execute(
                "UPDATE jobs SET state = 'running', attempts = ?, lease = ?, worker_id = ?, pid = NULL,"
                " heartbeat = ?, started = ?, updated = ?, progress = 0, step = NULL, message = ?"
                " WHERE id = ? AND state = 'queued'",
                (attempt, lease, worker_id, now, now, now, f"attempt {attempt} started", row["id"]),
            )
            if cur.rowcount != 1:  # cannot happen under BEGIN IMMEDIATE; never hand out a job twice
                return None
        return Claim(row["id"], lease, attempt, row["kind"], config, resources)

    def _fenced(self, job_id: int, lease: str, sets: str, params: Sequence[Any]) -> bool:
        with self._write() as db:
            cur = db.execute(f"UPDATE jobs SET {sets}, updated = ? WHERE id = ? AND lease = ? AND state = 'running'",
                             (*params, time.time(), int(job_id), lease))
            return cur.rowcount == 1

    def heartbeat(self, job_id: int, lease: str) -> bool:
        """Record that the attempt is alive; False when the lease is no longer valid."""
        return self._fenced(job_id, lease, "heartbeat = ?", (time.time(),))

    def set_pid(self, job_id: int, lease: str, pid: int | None) -> bool:
        """Record the OS pid of the attempt's process."""
        return self._fenced(job_id, lease, "pid = ?", (pid,))

    def report_progress(self, job_id: int, lease: str, fraction: float, *, step: int | None = None,
                        message: str = "") -> tuple[bool, bool]:
        """Write progress of a running attempt.

        Returns:
            (alive, cancel_requested): alive is False when the lease was lost (stop the attempt).
        """
        with self._write() as db:
            row = db.execute(
                "UPDATE jobs SET progress = ?, step = COALESCE(?, step), message = ?, updated = ?"
                " WHERE id = ? AND lease = ? AND state = 'running' RETURNING cancel_requested",
                (min(1.0, max(0.0, float(fraction))), step, message, time.time(), int(job_id), lease),
            ).fetchone()
        return (row is not None, bool(row["cancel_requested"]) if row is not None else True)

    def cancel_requested(self, job_id: int, lease: str) -> bool:
        """True when cancel was asked for, or when the lease is no longer valid."""
        rows = self._query("SELECT cancel_requested FROM jobs WHERE id = ? AND lease = ? AND state = 'running'",
                           (int(job_id), lease))
        return not rows or bool(rows[0]["cancel_requested"])

    def add_metrics(self, job_id: int, lease: str, points: Iterable[tuple[str, float, int]]) -> bool:
        """Append (name, value, step) points to the job's metric stream (fenced by the lease)."""
        points = list(points)
        now = time.time()
        with self._write() as db:
            row = db.execute("SELECT attempts FROM jobs WHERE id = ? AND lease = ? AND state = 'running'",
                             (int(job_id), lease)).fetchone()
            if row is None:
                return False
            db.executemany("INSERT INTO job_metrics (job_id, attempt, name, step, value, t) VALUES (?, ?, ?, ?, ?, ?)",
                           [(int(job_id), row["attempts"], str(n), int(s), float(v), now) for n, v, s in points])
        return True

    def add_artifact(self, job_id: int, lease: str, path: str) -> bool:
        """Record a file the job produced (`path` relative to the workspace)."""
        with self._write() as db:
            row = db.execute("SELECT attempts FROM jobs WHERE id = ? AND lease = ? AND state = 'running'",
                             (int(job_id), lease)).fetchone()
            if row is None:
                return False
            db.execute("INSERT OR REPLACE INTO job_artifacts (job_id, path, attempt, t) VALUES (?, ?, ?, ?)",
                       (int(job_id), path, row["attempts"], time.time()))
        return True

    def append_log(self, job_id: int, attempt: int, lines: Iterable[str]) -> None:
        """Append lines to the job's log tail (keeps the last LOG_KEEP_LINES lines)."""
        now = time.time()
        rows = [(int(job_id), int(attempt), now, line[:LOG_LINE_CHARS]) for line in lines]
        if not rows:
            return
        with self._write() as db:
            db.executemany("INSERT INTO job_logs (job_id, attempt, t, line) VALUES (?, ?, ?, ?)", rows)
            db.execute(
                "DELETE FROM job_logs WHERE job_id = ? AND seq <= (SELECT seq FROM job_logs WHERE job_id = ?"
                " ORDER BY seq DESC LIMIT 1 OFFSET ?)", (int(job_id), int(job_id), LOG_KEEP_LINES))

    def finish(self, job_id: int, lease: str, state: JobState, *, result: dict[str, Any] | None = None,
               error: str | None = None, message: str | None = None) -> bool:
        """Move a running attempt to a terminal state; False (and no change) when its lease was lost."""
        state = JobState(state)
        if not state.terminal:
            raise ValueError(f"state must be terminal, got {state.value!r}")
        now = time.time()
        text = message if message is not None else (error or state.value)
        return self._fenced(
            job_id, lease,
            "state = ?, result = ?, error = ?, message = ?, finished = ?, progress = CASE WHEN ? THEN 1.0 "
            "ELSE progress END, pid = NULL, lease = NULL",
            (state.value, json.dumps(result) if result is not None else None, error, text, now,
             state is JobState.SUCCEEDED),
        )

    def requeue(self, job_id: int, lease: str, *, reason: str) -> bool:
        """Put a running attempt back in the queue (its worker is shutting down); keeps its checkpoint.

        The interrupted run still counts in `attempts` (and so against `max_attempts`).
        """
        return self._fenced(job_id, lease, "state = 'queued', lease = NULL, pid = NULL, worker_id = NULL, "
                            "message = ?", (reason,))

    def expire(self, *, timeout: float, now: float | None = None) -> list[tuple[int, JobState]]:
        """Re-queue (or fail, past max_attempts) running jobs whose heartbeat is older than `timeout` s.

        Returns:
            (job id, new state) of each job changed.
        """
        now = time.time() if now is None else now
        changed: list[tuple[int, JobState]] = []
        if not self._query("SELECT 1 FROM jobs WHERE state = 'running' AND heartbeat < ? LIMIT 1", (now - timeout,)):
            return changed  # the common case: no write lock taken
        with self._write() as db:
            rows = db.execute("SELECT id, attempts, max_attempts, cancel_requested, worker_id FROM jobs"
                              " WHERE state = 'running' AND heartbeat < ?", (now - timeout,)).fetchall()
            for row in rows:
                lost = f"worker {row['worker_id']} stopped sending heartbeats (> {timeout:g} s)"
                if row["cancel_requested"]:
                    new, msg, err = JobState.CANCELLED, f"cancelled ({lost})", None
                elif row["attempts"] >= row["max_attempts"]:
                    new, msg = JobState.FAILED, f"{lost}; gave up after {row['attempts']} attempt(s)"
                    err = msg
                else:
                    new, msg, err = JobState.QUEUED, f"re-queued: {lost}", None
                db.execute(
                    "UPDATE jobs SET state = ?, message = ?, error = ?, lease = NULL, pid = NULL, updated = ?,"
                    " finished = CASE WHEN ? THEN ? ELSE finished END WHERE id = ?",
                    (new.value, msg, err, now, new.terminal, now, row["id"]))
                changed.append((row["id"], new))
        return changed

    # ---- workers ---------------------------------------------------------------------------------

    def register_worker(self, worker_id: str, *, host: str, pid: int, executor: str, concurrency: int) -> None:
        """Record a worker process that starts serving this store."""
        now = time.time()
        with self._write() as db:
            db.execute("INSERT OR REPLACE INTO workers (id, host, pid, executor, concurrency, started, heartbeat,"
                       " stopped) VALUES (?, ?, ?, ?, ?, ?, ?, NULL)",
                       (worker_id, host, pid, executor, concurrency, now, now))

    def worker_heartbeat(self, worker_id: str, *, stopped: bool = False) -> None:
        """Record that a worker is alive (or, with stopped=True, that it stopped)."""
        now = time.time()
        with self._write() as db:
            db.execute("UPDATE workers SET heartbeat = ?, stopped = CASE WHEN ? THEN ? ELSE stopped END"
                       " WHERE id = ?", (now, stopped, now, worker_id))

    def workers(self, *, alive_within: float | None = 30.0) -> list[WorkerInfo]:
        """Workers not stopped and heard from within `alive_within` s (all ever seen when None)."""
        if alive_within is None:
            rows = self._query("SELECT * FROM workers ORDER BY started")
        else:
            rows = self._query("SELECT * FROM workers WHERE stopped IS NULL AND heartbeat >= ? ORDER BY started",
                               (time.time() - alive_within,))
        return [WorkerInfo(r["id"], r["host"], r["pid"], r["executor"], r["concurrency"], r["started"],
                           r["heartbeat"], r["stopped"]) for r in rows]


def _json_or_none(text: Any) -> Any:
    try:
        return json.loads(text) if text is not None else None
    except (TypeError, ValueError):
        return None


def _decode_row(row: sqlite3.Row) -> tuple[dict[str, Any] | None, Resources, str | None]:
    """(config, resources, problem) of a job row: the one place stored JSON is read back.

    A row whose config is not a JSON object (or whose resources do not parse) gets `problem`, a message naming
    the job and what to do, instead of raising: listing, status and claiming go on, and that job fails alone.
    """
    config = _json_or_none(row["config"])
    try:
        resources = Resources.from_dict(_json_or_none(row["resources"]))
        bad_resources = None
    except (TypeError, ValueError) as exc:
        resources, bad_resources = Resources(), str(exc)
    if not isinstance(config, dict):
        return None, resources, (f"the stored config of job {row['id']} is not a JSON object (its database row was "
                                 f"damaged: {str(row['config'])[:60]!r}); resubmit the job")
    if bad_resources is not None:
        return config, resources, (f"the stored resources of job {row['id']} are unreadable ({bad_resources}); "
                                   "resubmit the job")
    return config, resources, None

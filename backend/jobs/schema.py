"""Schema of the job store: ordered SQL migrations, tracked with `PRAGMA user_version`.

`MIGRATIONS[i]` brings a database from user_version i to i + 1. Append new migrations, never edit an old
one: every database in the field is at one of these versions.
"""

from __future__ import annotations

__all__ = ["MIGRATIONS", "SCHEMA_VERSION", "split_sql"]

# Ordered migrations: MIGRATIONS[i] brings a database from user_version i to i + 1. Append, never edit.
MIGRATIONS: tuple[str, ...] = (
    # 0 -> 1: jobs, their logs, metric streams and artifacts.
    """
    CREATE TABLE jobs (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        kind TEXT NOT NULL,
        config TEXT NOT NULL,
        priority INTEGER NOT NULL DEFAULT 0,
        resources TEXT NOT NULL,
        max_attempts INTEGER NOT NULL,
        state TEXT NOT NULL,
        attempts INTEGER NOT NULL DEFAULT 0,
        lease TEXT,
        worker_id TEXT,
        pid INTEGER,
        heartbeat REAL,
        progress REAL NOT NULL DEFAULT 0,
        step INTEGER,
        message TEXT NOT NULL DEFAULT '',
        cancel_requested INTEGER NOT NULL DEFAULT 0,
        result TEXT,
        error TEXT,
        created REAL NOT NULL,
        started REAL,
        finished REAL,
        updated REAL NOT NULL
    );
    CREATE INDEX jobs_by_claim_order ON jobs (state, priority DESC, id);
    CREATE TABLE job_logs (
        seq INTEGER PRIMARY KEY AUTOINCREMENT,
        job_id INTEGER NOT NULL REFERENCES jobs (id),
        attempt INTEGER NOT NULL,
        t REAL NOT NULL,
        line TEXT NOT NULL
    );
    CREATE INDEX job_logs_by_job ON job_logs (job_id, seq);
    CREATE TABLE job_metrics (
        seq INTEGER PRIMARY KEY AUTOINCREMENT,
        job_id INTEGER NOT NULL REFERENCES jobs (id),
        attempt INTEGER NOT NULL,
        name TEXT NOT NULL,
        step INTEGER NOT NULL,
        value REAL NOT NULL,
        t REAL NOT NULL
    );
    CREATE INDEX job_metrics_by_job ON job_metrics (job_id, name, seq);
    CREATE TABLE job_artifacts (
        job_id INTEGER NOT NULL REFERENCES jobs (id),
        path TEXT NOT NULL,
        attempt INTEGER NOT NULL,
        t REAL NOT NULL,
        PRIMARY KEY (job_id, path)
    );
    """,
    # 1 -> 2: registry of worker processes, so the studio can tell whether anything will run a job.
    """
    CREATE TABLE workers (
        id TEXT PRIMARY KEY,
        host TEXT NOT NULL,
        pid INTEGER NOT NULL,
        executor TEXT NOT NULL,
        concurrency INTEGER NOT NULL,
        started REAL NOT NULL,
        heartbeat REAL NOT NULL,
        stopped REAL
    );
    """,
)
SCHEMA_VERSION = len(MIGRATIONS)


def split_sql(script: str) -> list[str]:
    """Split a migration into statements (they contain no semicolons inside literals)."""
    return [s.strip() for s in script.split(";") if s.strip()]

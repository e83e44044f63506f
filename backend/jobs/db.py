"""The job database's connection: SQLite in WAL mode, one write transaction at a time, versioned schema.

Every process that touches jobs opens its own connection on the same file. Writes take the database's write lock
up front (`BEGIN IMMEDIATE`), so a claim is atomic across processes. The schema is versioned with
`PRAGMA user_version` and upgraded by the ordered `MIGRATIONS` (backend.jobs.schema); a database written by a
newer version is refused with a clear error instead of being damaged.
"""

from __future__ import annotations

import os
import sqlite3
import threading
from pathlib import Path
from typing import Any, Sequence

from backend.errors import JobError
from backend.jobs.schema import MIGRATIONS, SCHEMA_VERSION, split_sql

__all__ = ["Database"]


class Database:
    """One connection to a job database, safe to share between threads of one process.

    Args:
        path: the SQLite file (created with its folder if missing, and upgraded to the current schema).
        timeout: seconds a write waits for another process's lock before failing.
    """

    def __init__(self, path: str | os.PathLike[str], *, timeout: float = 30.0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.lock = threading.RLock()
        try:
            self.conn = sqlite3.connect(self.path, timeout=timeout, isolation_level=None, check_same_thread=False)
            self.conn.row_factory = sqlite3.Row
            self.conn.execute(f"PRAGMA busy_timeout = {int(timeout * 1000)}")
            mode = self.conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
        except sqlite3.DatabaseError as exc:
            raise JobError(f"{self.path} is not a usable job database ({exc}); move it away (e.g. to "
                           f"{self.path.name}.broken) to start afresh") from exc
        if mode.lower() != "wal":
            raise JobError(f"{self.path}: cannot switch the job database to WAL mode (got {mode!r}); use a local disk")
        try:
            self.conn.execute("PRAGMA synchronous = NORMAL")
            self.conn.execute("PRAGMA foreign_keys = ON")
            self._migrate()
        except sqlite3.DatabaseError as exc:
            raise JobError(f"{self.path} is not a usable job database ({exc}); move it away (e.g. to "
                           f"{self.path.name}.broken) to start afresh") from exc

    def close(self) -> None:
        """Close the connection (the handle is unusable afterwards)."""
        with self.lock:
            self.conn.close()

    def schema_version(self) -> int:
        """The database's `PRAGMA user_version`."""
        with self.lock:
            return int(self.conn.execute("PRAGMA user_version").fetchone()[0])

    def _migrate(self) -> None:
        version = self.schema_version()
        if version > SCHEMA_VERSION:
            raise JobError(self._newer_message(version))
        if version == SCHEMA_VERSION:
            return
        with self.write():
            version = int(self.conn.execute("PRAGMA user_version").fetchone()[0])  # another process may have won
            if version > SCHEMA_VERSION:
                raise JobError(self._newer_message(version))
            for target in range(version + 1, SCHEMA_VERSION + 1):
                for statement in split_sql(MIGRATIONS[target - 1]):
                    self.conn.execute(statement)
                self.conn.execute(f"PRAGMA user_version = {target}")

    def _newer_message(self, version: int) -> str:
        return (
            f"{self.path} was written by a newer RepSAM Studio (job schema version {version}; this version "
            f"understands up to {SCHEMA_VERSION}). Upgrade RepSAM Studio, or point --workspace elsewhere."
        )

    class _Tx:
        def __init__(self, db: Database) -> None:
            self.db = db

        def __enter__(self) -> sqlite3.Connection:
            self.db.lock.acquire()
            try:
                self.db.conn.execute("BEGIN IMMEDIATE")
            except BaseException:
                self.db.lock.release()
                raise
            return self.db.conn

        def __exit__(self, exc_type: object, *rest: object) -> None:
            try:
                self.db.conn.execute("COMMIT" if exc_type is None else "ROLLBACK")
            finally:
                self.db.lock.release()

    def write(self) -> Database._Tx:
        """Context manager: one write transaction holding the database's write lock; yields the connection."""
        return Database._Tx(self)

    def query(self, sql: str, params: Sequence[Any] = ()) -> list[sqlite3.Row]:
        """Rows of one read."""
        with self.lock:
            return self.conn.execute(sql, params).fetchall()

"""The SQLite job store: submit/claim/finish, fencing, expiry, cancel, logs, migrations, concurrent claims."""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

import backend
from backend.errors import ConfigError, JobError
from backend.jobs import store as store_module
from backend.jobs.spec import JobSpec, JobState
from backend.jobs.store import MIGRATIONS, SCHEMA_VERSION, JobStore


@pytest.fixture
def store(tmp_path):
    s = JobStore(tmp_path / "jobs.sqlite3")
    yield s
    s.close()


def _submit(store: JobStore, n: int = 1, **spec) -> list[int]:
    return [store.submit(JobSpec("sleep", {"seconds": 0, "steps": 1}, **spec)) for _ in range(n)]


def test_database_is_wal_and_current_schema(store):
    assert store.schema_version() == SCHEMA_VERSION == len(MIGRATIONS)
    with sqlite3.connect(store.path) as raw:
        assert raw.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_malformed_config_stores_nothing(store):
    with pytest.raises(ConfigError, match="steps"):
        store.submit(JobSpec("sleep", {"steps": -3}))
    with pytest.raises(ConfigError, match="unknown job kind"):
        store.submit(JobSpec("no-such-kind", {}))
    assert store.list() == []


def test_claim_order_is_priority_then_fifo(store):
    low, high1, high2 = _submit(store, priority=0)[0], _submit(store, priority=5)[0], _submit(store, priority=5)[0]
    order = [store.claim("w").job_id for _ in range(3)]
    assert order == [high1, high2, low]
    assert store.claim("w") is None
    assert all(s.state is JobState.RUNNING and s.attempts == 1 and s.worker == "w" for s in store.list())


def test_finish_records_result_and_progress(store):
    (job_id,) = _submit(store)
    claim = store.claim("w")
    assert store.report_progress(job_id, claim.lease, 0.5, step=3, message="half") == (True, False)
    assert store.add_metrics(job_id, claim.lease, [("loss", 0.7, 1), ("loss", 0.5, 2)])
    assert store.finish(job_id, claim.lease, JobState.SUCCEEDED, result={"x": 1})
    status = store.get(job_id)
    assert (status.state, status.progress, status.step, status.result) == (JobState.SUCCEEDED, 1.0, 3, {"x": 1})
    assert status.finished >= status.started >= status.created
    points = store.metrics(job_id, name="loss")
    assert [(p.step, p.value) for p in points] == [(1, 0.7), (2, 0.5)]
    assert store.metrics(job_id, after=points[0].seq) == points[1:]


def test_stale_lease_cannot_touch_a_requeued_job(store):
    (job_id,) = _submit(store)
    old = store.claim("w1")
    assert store.expire(timeout=0.0, now=time.time() + 1) == [(job_id, JobState.QUEUED)]
    new = store.claim("w2")
    assert new.attempt == 2 and new.lease != old.lease
    assert not store.heartbeat(job_id, old.lease)
    assert store.report_progress(job_id, old.lease, 0.9) == (False, True)
    assert not store.finish(job_id, old.lease, JobState.SUCCEEDED, result={"stale": True})
    assert store.finish(job_id, new.lease, JobState.SUCCEEDED, result={"stale": False})
    assert store.get(job_id).result == {"stale": False}


def test_expiry_requeues_until_max_attempts_then_fails(store):
    (job_id,) = _submit(store, max_attempts=2)
    for expected in (JobState.QUEUED, JobState.FAILED):
        store.claim("w")
        assert store.expire(timeout=1.0, now=time.time() + 5) == [(job_id, expected)]
    status = store.get(job_id)
    assert status.attempts == 2 and "gave up after 2" in status.error
    fresh = _submit(store)[0]
    store.claim("w")
    assert store.expire(timeout=1.0) == []  # heartbeat is recent
    assert store.get(fresh).state is JobState.RUNNING


def test_cancel_queued_and_running(store):
    queued, running = _submit(store, 2)
    claim = store.claim("w")
    assert claim.job_id == queued
    store.cancel(running)  # still queued: cancelled at once, never claimed
    assert store.get(running).state is JobState.CANCELLED and store.claim("w") is None
    status = store.cancel(queued)
    assert status.state is JobState.RUNNING and status.cancel_requested
    assert store.report_progress(queued, claim.lease, 0.1) == (True, True)
    with pytest.raises(JobError, match="no job 999"):
        store.cancel(999)


def test_log_tail_keeps_the_last_lines(store, monkeypatch):
    monkeypatch.setattr(store_module, "LOG_KEEP_LINES", 50)
    (job_id,) = _submit(store)
    for chunk in range(3):
        store.append_log(job_id, 1, [f"line {chunk * 40 + i}" for i in range(40)])
    tail = store.log_tail(job_id, lines=1000)
    assert len(tail) == 50 and tail[-1] == "line 119" and tail[0] == "line 70"
    assert store.log_tail(job_id, lines=2) == ["line 118", "line 119"]


def test_migration_from_first_schema_keeps_jobs(tmp_path):
    path = tmp_path / "old.sqlite3"
    with sqlite3.connect(path) as raw:
        raw.executescript(MIGRATIONS[0])
        raw.execute("PRAGMA user_version = 1")
        raw.execute("INSERT INTO jobs (kind, config, resources, max_attempts, state, created, updated)"
                    " VALUES ('sleep', '{}', ?, 3, 'queued', 1.0, 1.0)", (json.dumps({"num_cpus": 1.0}),))
    with JobStore(path) as upgraded:
        assert upgraded.schema_version() == SCHEMA_VERSION
        assert [s.kind for s in upgraded.list()] == ["sleep"]
        assert upgraded.workers(alive_within=None) == []  # table added by migration 2


def test_newer_schema_is_refused_untouched(tmp_path):
    path = tmp_path / "new.sqlite3"
    with sqlite3.connect(path) as raw:
        raw.execute("CREATE TABLE future (x)")
        raw.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    with pytest.raises(JobError, match=rf"newer RepSAM Studio.*version {SCHEMA_VERSION + 1}.*Upgrade"):
        JobStore(path)
    with sqlite3.connect(path) as raw:
        assert raw.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION + 1
        assert raw.execute("SELECT name FROM sqlite_master").fetchall() == [("future",)]


def test_garbage_file_is_a_clear_error(tmp_path):
    path = tmp_path / "jobs.sqlite3"
    path.write_bytes(b"this is not a database at all" * 100)
    with pytest.raises(JobError, match="not a usable job database"):
        JobStore(path)


_CLAIMER = """
import sys
from backend.jobs.spec import JobState
from backend.jobs.store import JobStore
store = JobStore(sys.argv[1])
sys.stdout.write("ready\\n"); sys.stdout.flush()
sys.stdin.readline()
while (claim := store.claim(sys.argv[2])) is not None:
    store.finish(claim.job_id, claim.lease, JobState.SUCCEEDED, result={"by": sys.argv[2]})
    print(claim.job_id, flush=True)
"""


def test_concurrent_processes_never_claim_the_same_job(store):
    ids = set(_submit(store, 200))
    env = {**os.environ, "PYTHONPATH": str(Path(backend.__file__).resolve().parent.parent)}
    procs = [subprocess.Popen([sys.executable, "-c", _CLAIMER, str(store.path), f"c{i}"], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True, env=env) for i in range(4)]
    for p in procs:
        assert p.stdout.readline().strip() == "ready"
    for p in procs:  # release them together
        p.stdin.write("go\n")
        p.stdin.flush()
    claimed = []
    for p in procs:
        out, _ = p.communicate(timeout=60)
        assert p.returncode == 0
        claimed += [int(x) for x in out.split()]
    assert len(claimed) == len(set(claimed)) == 200 and set(claimed) == ids
    by = {s.id: s.result["by"] for s in store.list()}
    assert all(s.state is JobState.SUCCEEDED and s.attempts == 1 for s in store.list())
    assert len(set(by.values())) >= 2, "the claimers did not actually race"


def test_versions_change_exactly_when_a_status_does(store):
    a, b = _submit(store, 2)
    v0 = store.versions([a, b, 999])
    assert set(v0) == {a, b}  # a missing id is left out
    assert store.versions([a, b]) == v0  # nothing happened: nothing to re-read
    claim = store.claim("w")
    assert claim.job_id == a
    v1 = store.versions([a, b])
    assert v1[a] != v0[a] and v1[b] == v0[b]  # claimed: running, attempt 1
    store.report_progress(a, claim.lease, 0.5, step=1, message="half")
    v2 = store.versions([a])
    assert v2[a] != v1[a]
    store.add_artifact(a, claim.lease, "out.json")
    v3 = store.versions([a])
    assert v3[a] != v2[a]  # a new artifact is a change of the status too
    store.finish(a, claim.lease, JobState.SUCCEEDED)
    assert store.versions([a])[a] != v3[a]
    assert len(store.versions(range(1, 1200))) == 2  # more ids than SQLite binds at once

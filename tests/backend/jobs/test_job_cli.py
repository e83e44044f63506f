"""`python -m backend.jobs ...` as a user runs it: submit prints an id, status --json, cancel, list, errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import backend
from backend.jobs import JobQueue
from backend.jobs.spec import JobState, JobStatus

_ENV = {**os.environ, "PYTHONPATH": str(Path(backend.__file__).resolve().parent.parent)}


def _cli(*args: str, workspace: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "backend.jobs", *args, "--workspace", str(workspace)],
                          capture_output=True, text=True, env=_ENV, timeout=60)


def test_submit_status_list_cancel(workspace):
    out = _cli("submit", "sleep", "--config", '{"seconds": 3, "steps": 3}', "--priority", "2", workspace=workspace)
    assert out.returncode == 0, out.stderr
    job_id = int(out.stdout.strip())

    out = _cli("status", str(job_id), "--json", workspace=workspace)
    status = JobStatus.from_json(out.stdout)
    assert (status.id, status.kind, status.state, status.priority) == (job_id, "sleep", JobState.QUEUED, 2)
    assert status.config["seconds"] == 3 and status.config["steps"] == 3

    out = _cli("list", "--json", workspace=workspace)
    assert [s["id"] for s in json.loads(out.stdout)] == [job_id]

    out = _cli("cancel", str(job_id), workspace=workspace)
    assert out.returncode == 0 and "cancelled" in out.stdout
    with JobQueue(workspace) as queue:
        assert queue.status(job_id).state is JobState.CANCELLED


def test_user_errors_exit_2_with_a_reason_and_store_nothing(workspace):
    bad = _cli("submit", "sleep", "--config", '{"steps": 0}', workspace=workspace)
    assert bad.returncode == 2 and "SleepConfig.steps must be an integer in [1, " in bad.stderr
    bad = _cli("submit", "sleep", "--config", "{not json", workspace=workspace)
    assert bad.returncode == 2 and "must be JSON" in bad.stderr
    bad = _cli("status", "41", workspace=workspace)
    assert bad.returncode == 2 and "no job 41" in bad.stderr
    with JobQueue(workspace) as queue:
        assert queue.list() == []

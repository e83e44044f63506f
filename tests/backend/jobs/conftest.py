"""Fixtures of the job queue tests: a fresh workspace, its queue, real worker subprocesses, polling waits."""

from __future__ import annotations

import os
from typing import Any, Callable

import pytest

from backend.jobs import JobQueue, start_worker_process
from tests.helpers import wait_until as _wait_until


def pid_alive(pid: int) -> bool:
    """True while a process with this pid exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False
    except OSError:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True


@pytest.fixture
def wait_until() -> Callable[..., Any]:
    return _wait_until


@pytest.fixture
def alive() -> Callable[[int], bool]:
    return pid_alive


@pytest.fixture
def workspace(tmp_path):
    return tmp_path / "ws"


@pytest.fixture
def queue(workspace):
    q = JobQueue(workspace)
    yield q
    q.close()


@pytest.fixture
def start_worker(workspace):
    """Start real worker subprocesses on the test workspace; all are killed at teardown."""
    started = []

    def start(**options: Any):
        options.setdefault("heartbeat_timeout", 30.0)
        options.setdefault("poll_interval", 0.05)
        handle = start_worker_process(workspace, **options)
        started.append(handle)
        return handle

    yield start
    for handle in started:
        handle.stop(timeout=5.0)

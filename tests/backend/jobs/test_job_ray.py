"""The Ray executor against a local Ray (one module-scoped `ray.init(num_cpus=1)`): reports are mirrored."""

from __future__ import annotations

import os
import threading
from pathlib import Path

import pytest

import backend

os.environ.setdefault("RAY_ENABLE_UV_RUN_RUNTIME_ENV", "0")
ray = pytest.importorskip("ray", reason="the optional 'ray' extra is not installed")

from backend.jobs import JobQueue  # noqa: E402
from backend.jobs.spec import JobState, Resources  # noqa: E402
from backend.jobs.worker import Worker, WorkerConfig  # noqa: E402

pytestmark = pytest.mark.ray


@pytest.fixture(scope="module")
def ray_worker(tmp_path_factory):
    """A worker with the Ray executor, in a thread of the test process, on a local one-CPU Ray."""
    workspace = tmp_path_factory.mktemp("ray") / "ws"
    root = str(Path(backend.__file__).resolve().parent.parent)
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False, configure_logging=False,
             runtime_env={"env_vars": {"PYTHONPATH": root, "RAY_ENABLE_UV_RUN_RUNTIME_ENV": "0"}})
    worker = Worker(WorkerConfig(workspace=str(workspace), executor="ray", concurrency=1, poll_interval=0.05,
                                 cancel_grace_s=2.0))
    thread = threading.Thread(target=worker.run, daemon=True)
    thread.start()
    yield worker
    worker.stop()
    thread.join(30)
    ray.shutdown()


@pytest.fixture
def ray_queue(ray_worker):
    with JobQueue(ray_worker.workspace) as queue:
        yield queue


def test_ray_job_is_mirrored_into_the_store(ray_queue, ray_worker):
    job_id = ray_queue.submit("sleep", {"seconds": 0.3, "steps": 3}, resources={"num_cpus": 1})
    status = ray_queue.wait(job_id, timeout=60)
    assert status.state is JobState.SUCCEEDED, ray_queue.log_tail(job_id)
    assert status.result["runs"] == 1 and status.result["steps"] == 3
    assert status.worker == ray_worker.id and status.resources == Resources(num_cpus=1)
    assert [p.step for p in ray_queue.metrics(job_id, name="loss")] == [1, 2, 3]
    assert status.artifacts == (f"runs/job-{job_id:06d}/sleep_result.json",)
    log = "\n".join(ray_queue.log_tail(job_id))
    assert "submitted to Ray with {'num_cpus': 1.0, 'num_gpus': 0.0}" in log and "on Ray node" in log
    assert ray_queue.workers()[0].executor == "ray"


def test_ray_job_failure_and_cancel(ray_queue):
    failing = ray_queue.submit("sleep", {"seconds": 0.1, "steps": 2, "fail_at_step": 1})
    status = ray_queue.wait(failing, timeout=60)
    assert status.state is JobState.FAILED and "fail_at_step" in status.error
    assert any("RuntimeError: sleep job asked to fail" in line for line in ray_queue.log_tail(failing))

    long = ray_queue.submit("sleep", {"seconds": 60, "steps": 600})
    for status in ray_queue.watch(long, interval=0.05, timeout=60):
        if (status.step or 0) >= 1:
            break
    ray_queue.cancel(long)
    status = ray_queue.wait(long, timeout=15)
    assert status.state is JobState.CANCELLED and status.step < 600

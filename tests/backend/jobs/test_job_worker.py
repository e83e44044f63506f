"""Real worker processes on a real store: running, failing, crashing, cancelling, dying, restarting."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import backend
from backend.jobs import JobQueue
from backend.jobs.context import job_dirs
from backend.jobs.spec import JobState
from tests.helpers import JOB_START_MODES as START_MODES


def _runs(workspace, job_id) -> list[str]:
    """Lines of the sleep kind's own run record (one per execution of the job)."""
    path = job_dirs(workspace, job_id)[1] / "runs.log"
    return path.read_text().splitlines() if path.exists() else []


def test_job_runs_with_progress_metrics_log_and_artifact(queue, workspace, start_worker, wait_until):
    worker = start_worker()
    assert wait_until(lambda: queue.workers(), what="the worker to register")[0].pid == worker.pid
    seen = []
    job_id = queue.submit("sleep", {"seconds": 0.6, "steps": 3})
    sub = queue.subscribe(job_id, seen.append, interval=0.02)
    status = queue.wait(job_id, timeout=30)
    wait_until(lambda: not sub.active, what="the subscription to end")
    assert status.state is JobState.SUCCEEDED, queue.log_tail(job_id)
    assert status.result == {"steps": 3, "resumed_from": 0, "steps_run": 3, "runs": 1, "attempt": 1}
    assert status.progress == 1.0 and status.step == 3 and status.attempts == 1
    assert status.artifacts == (f"runs/job-{job_id:06d}/sleep_result.json",)
    assert (workspace / status.artifacts[0]).exists()
    assert [(p.step, round(p.value, 6)) for p in queue.metrics(job_id, name="loss")] == [
        (1, 0.5), (2, round(1 / 3, 6)), (3, 0.25)]
    wait_until(lambda: any("succeeded" in line for line in queue.log_tail(job_id)), what="the log tail")
    assert any(f"[job {job_id}] attempt 1" in line for line in queue.log_tail(job_id))
    assert seen[-1].state is JobState.SUCCEEDED and sub.error is None
    assert JobState.RUNNING in {s.state for s in seen}


@pytest.mark.parametrize("start", ["cold", "warm"])
def test_raising_and_segfaulting_jobs_fail_alone(queue, workspace, start_worker, wait_until, start):
    worker = start_worker(concurrency=2, **START_MODES[start])
    raises = queue.submit("sleep", {"seconds": 0.1, "steps": 2, "fail_at_step": 1})
    segfault = queue.submit("sleep", {"seconds": 0.1, "steps": 2, "crash_at_step": 1, "crash": "segfault"})
    killed = queue.submit("sleep", {"seconds": 0.1, "steps": 2, "crash_at_step": 0, "crash": "kill"})
    after = queue.submit("sleep", {"seconds": 0.1, "steps": 1})

    status = queue.wait(raises, timeout=30)
    assert status.state is JobState.FAILED and "fail_at_step" in status.error
    log = wait_until(lambda: (text := "\n".join(queue.log_tail(raises))) and "RuntimeError: sleep job" in text
                     and text, what="the traceback in the log")  # the log tail trails by one worker poll
    assert "Traceback (most recent call last)" in log and 'run_sleep\n    raise RuntimeError' in log

    status = queue.wait(segfault, timeout=30)
    assert status.state is JobState.FAILED and "SIGSEGV" in status.error
    wait_until(lambda: "Fatal Python error: Segmentation fault" in "\n".join(queue.log_tail(segfault)),
               what="faulthandler's trace in the log")
    assert queue.wait(killed, timeout=30).error.startswith("job process was killed by SIGKILL")
    assert queue.wait(after, timeout=30).state is JobState.SUCCEEDED
    assert worker.alive
    assert all(queue.status(j).attempts == 1 for j in (raises, segfault, killed))  # failures are not retried


def test_cancel_stops_a_running_job_within_seconds(queue, start_worker, wait_until, alive):
    start_worker()
    job_id = queue.submit("sleep", {"seconds": 60, "steps": 600})
    wait_until(lambda: (queue.status(job_id).step or 0) >= 1, what="the job to make progress")
    pid = queue.store.pid(job_id)
    queue.cancel(job_id)
    status = queue.wait(job_id, timeout=10)
    assert status.state is JobState.CANCELLED
    # the job saw the request and stopped by itself, before the worker's grace of 3 s ran out (no kill)
    log = wait_until(lambda: (text := "\n".join(queue.log_tail(job_id))) and f"[job {job_id}] cancelled:" in text
                     and text, what="the job's own 'cancelled' line in its log")
    assert "did not stop within" not in log and (queue.status(job_id).step or 0) < 600
    wait_until(lambda: not alive(pid), timeout=5, what="the job process to exit")


@pytest.mark.parametrize("start", ["cold", "warm"])
def test_cancel_kills_a_job_that_does_not_react(queue, start_worker, wait_until, alive, start):
    start_worker(**START_MODES[start])
    job_id = queue.submit("sleep", {"seconds": 60, "steps": 600})
    wait_until(lambda: queue.store.pid(job_id) and queue.status(job_id).step, what="the job to run")
    pid = queue.store.pid(job_id)
    os.kill(pid, signal.SIGSTOP)  # frozen: it can no longer see the cancel request
    t0 = time.monotonic()
    queue.cancel(job_id)
    status = queue.wait(job_id, timeout=15)
    assert status.state is JobState.CANCELLED
    assert time.monotonic() - t0 >= 3.0  # not before the default grace of 3 s (a bound the worker keeps)
    assert any("did not stop within 3 s; killed" in line for line in queue.log_tail(job_id))
    wait_until(lambda: not alive(pid), timeout=5, what="the frozen process to be killed")


@pytest.mark.slow
@pytest.mark.parametrize("start", ["cold", "warm"])
def test_kill9_worker_requeues_and_resumes_from_checkpoint(queue, workspace, start_worker, wait_until, alive, start):
    first = start_worker(heartbeat_timeout=2.0, **START_MODES[start])
    job_id = queue.submit("sleep", {"seconds": 3.0, "steps": 15})
    wait_until(lambda: (queue.status(job_id).step or 0) >= 4, what="the job to pass step 4")
    child = queue.store.pid(job_id)
    first.kill()  # SIGKILL: no cleanup at all
    wait_until(lambda: not alive(child), timeout=5, what="the job process to die with its worker")
    assert queue.status(job_id).state is JobState.RUNNING  # nobody knows yet

    start_worker(heartbeat_timeout=2.0, **START_MODES[start])
    status = queue.wait(job_id, timeout=40)
    assert status.state is JobState.SUCCEEDED and status.attempts == 2
    assert status.result["resumed_from"] >= 4 and status.result["runs"] == 2
    assert status.result["steps_run"] == 15 - status.result["resumed_from"]
    runs = _runs(workspace, job_id)
    assert [r.split()[0] for r in runs] == ["attempt=1", "attempt=2"]
    assert any("resuming after step" in line for line in queue.log_tail(job_id))
    assert sum(f"({start} start" in line for line in queue.log_tail(job_id, lines=400)) == 2  # both attempts


@pytest.mark.slow
def test_restart_keeps_every_job_and_resumes_the_interrupted_one(workspace, start_worker, wait_until, alive):
    with JobQueue(workspace) as queue:
        done = queue.submit("sleep", {"seconds": 0.1, "steps": 1})
        long = queue.submit("sleep", {"seconds": 4.0, "steps": 20})
        later = queue.submit("sleep", {"seconds": 0.1, "steps": 1}, priority=-1)
        worker = start_worker()
        assert queue.wait(done, timeout=30).state is JobState.SUCCEEDED
        wait_until(lambda: (queue.status(long).step or 0) >= 3, what="the long job to progress")
        child = queue.store.pid(long)
        assert worker.stop() == 0  # SIGTERM: clean shutdown
        assert not alive(child)

    with JobQueue(workspace) as queue:  # a fresh process view of the same workspace
        states = {s.id: s.state for s in queue.list()}
        assert states == {done: JobState.SUCCEEDED, long: JobState.QUEUED, later: JobState.QUEUED}
        assert "worker stopped" in queue.status(long).message
        start_worker()
        assert queue.wait(long, timeout=40).result["resumed_from"] >= 3
        assert queue.wait(later, timeout=30).state is JobState.SUCCEEDED
        assert queue.status(done).result["runs"] == 1


def test_concurrent_workers_never_run_a_job_twice(queue, workspace, start_worker):
    ids = [queue.submit("sleep", {"seconds": 0, "steps": 1}) for _ in range(16)]
    for _ in range(3):
        start_worker(concurrency=2)
    finals = [queue.wait(j, timeout=60) for j in ids]
    assert all(s.state is JobState.SUCCEEDED and s.attempts == 1 for s in finals)
    assert all(len(_runs(workspace, j)) == 1 for j in ids)


def test_worker_stops_when_the_process_that_started_it_dies(workspace, wait_until, alive):
    script = textwrap.dedent(f"""
        import sys, time
        from backend.jobs import start_worker_process
        w = start_worker_process({str(workspace)!r}, poll_interval=0.05)
        print(w.pid, flush=True)
        time.sleep(60)
    """)
    env = {**os.environ, "PYTHONPATH": str(Path(backend.__file__).resolve().parent.parent)}
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, env=env)
    worker_pid = int(parent.stdout.readline())
    assert alive(worker_pid)
    parent.kill()
    parent.wait()
    wait_until(lambda: not alive(worker_pid), timeout=10, what="the orphaned worker to stop")
    with JobQueue(workspace) as queue:
        assert queue.workers() == [] and queue.store.workers(alive_within=None)[0].stopped is not None


def test_warm_start_is_per_kind_and_can_be_switched_off(queue, start_worker, wait_until):
    """A kind registered warm forks from the worker's forkserver; the rest, and everything under --no-warm-start,
    start as a new interpreter. Every kind that runs a model is registered warm."""
    from backend.jobs.kinds import get_kind, kind_names

    assert {k for k in kind_names() if get_kind(k).warm} == set(kind_names()) - {"sleep"}

    def first_line(job: int) -> str:
        assert queue.wait(job, timeout=30).state is JobState.SUCCEEDED
        return wait_until(lambda: next((x for x in queue.log_tail(job) if "attempt 1" in x), None),
                          what="the attempt's first log line")

    worker = start_worker(**START_MODES["warm"])
    assert "(warm start: forked from the worker's forkserver)" in first_line(
        queue.submit("sleep", {"seconds": 0.1, "steps": 1}))
    worker.stop()
    # without warm_up_first the forkserver starts at the first warm job, which waits for it and forks too
    worker = start_worker(**{k: v for k, v in START_MODES["warm"].items() if k != "warm_up_first"})
    assert "(warm start" in first_line(queue.submit("sleep", {"seconds": 0.1, "steps": 1}))
    worker.stop()
    worker = start_worker()  # sleep is not a warm kind
    assert "(cold start: a new interpreter)" in first_line(queue.submit("sleep", {"seconds": 0.1, "steps": 1}))
    worker.stop()
    start_worker(warm_start=False, **START_MODES["warm"])
    assert "(cold start: a new interpreter)" in first_line(queue.submit("sleep", {"seconds": 0.1, "steps": 1}))


SLOW_WARM = {"warm_kinds": ("sleep",), "warm_modules": ("tests.slow_import",)}  # its forkserver takes ~4 s to come up


def test_a_job_waiting_for_the_forkserver_is_cancelled_unstarted_and_the_next_one_forks(queue, start_worker,
                                                                                         wait_until):
    """While the forkserver imports, a claimed warm job waits without a process: cancelling it then ends it at
    once (no process was ever started), and the job after it forks once the forkserver is up."""
    start_worker(**SLOW_WARM)
    first = queue.submit("sleep", {"seconds": 0.1, "steps": 1})
    wait_until(lambda: queue.status(first).state is JobState.RUNNING, what="the worker to claim the job")
    assert queue.store.pid(first) is None  # claimed, but no process yet: the forkserver is still importing
    queue.cancel(first)
    assert queue.wait(first, timeout=30).state is JobState.CANCELLED
    assert any("cancelled before it started" in x for x in queue.log_tail(first))
    second = queue.submit("sleep", {"seconds": 0.1, "steps": 1})
    assert queue.wait(second, timeout=60).state is JobState.SUCCEEDED
    assert any("(warm start: forked from the worker's forkserver)" in x for x in queue.log_tail(second))


def test_a_job_starts_cold_when_the_forkserver_is_not_ready_within_warm_wait(queue, start_worker):
    start_worker(warm_wait_s=0.5, **SLOW_WARM)
    job = queue.submit("sleep", {"seconds": 0.1, "steps": 1})
    assert queue.wait(job, timeout=60).state is JobState.SUCCEEDED
    log = queue.log_tail(job)
    assert any("not ready after 0.5 s; starting this job cold" in x for x in log)
    assert any("(cold start: a new interpreter)" in x for x in log)

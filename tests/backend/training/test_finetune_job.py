"""The finetune job kind's run function against a real JobContext: progress, metrics, artifacts, cancel + resume."""

from __future__ import annotations

import pytest

from backend.jobs.context import Cancelled, JobContext
from backend.training.job import run_finetune
from tests.backend.training.conftest import tiny_config


class ListReporter:
    """A Reporter that records what the job reports and asks to stop after `stop_after` progress calls."""

    def __init__(self, stop_after: int | None = None) -> None:
        self.progress_calls, self.metrics, self.artifacts, self.logs = [], [], [], []
        self.stop_after = stop_after

    def progress(self, fraction, step, message):
        self.progress_calls.append((fraction, step, message))
        return False

    def metric(self, name, value, step):
        self.metrics.append((name, value, step))

    def log(self, text):
        self.logs.append(text)

    def artifact(self, relpath):
        self.artifacts.append(relpath)

    def should_stop(self):
        return self.stop_after is not None and len(self.progress_calls) >= self.stop_after


def test_job_reports_and_records_artifacts(tmp_path):
    rep = ListReporter()
    ctx = JobContext(job_id=1, attempt=1, workspace=tmp_path, reporter=rep, cancel_poll_s=0)
    out = run_finetune(tiny_config("ignored", run_name="job", steps=2), ctx)
    assert out["run_dir"] == "runs/job" and out["steps"] == 2 and out["point"]["miou"] >= 0
    assert [m[2] for m in rep.metrics if m[0] == "loss"] == [1, 2]
    fr = [p[0] for p in rep.progress_calls]
    assert fr == sorted(fr) and fr[-1] == 1.0
    assert {"runs/job/config.json", "runs/job/metrics.json", "runs/job/adapter/adapter_model.safetensors"} <= set(rep.artifacts)


def test_cancel_checkpoints_and_a_retry_resumes(tmp_path):
    cfg = tiny_config("ignored", run_name="c", steps=3)
    first = ListReporter(stop_after=1)  # cancel arrives while step 1 is reported
    ctx = JobContext(job_id=2, attempt=1, workspace=tmp_path, reporter=first, cancel_poll_s=0)
    with pytest.raises(Cancelled):
        run_finetune(cfg, ctx)
    assert [m[2] for m in first.metrics] == [1]
    assert (tmp_path / "runs" / "c" / "checkpoint.pt").exists()
    rep = ListReporter()
    out = run_finetune(cfg, JobContext(job_id=2, attempt=2, workspace=tmp_path, reporter=rep, cancel_poll_s=0))
    assert out["steps"] == 3
    assert [m[2] for m in rep.metrics] == [2, 3]  # step 1 was done (and checkpointed) before the cancel

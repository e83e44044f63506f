"""Value types, configs and the kinds registry: validation that names the field, JSON round-trips."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

import backend
from backend.errors import ConfigError, JobError
from backend.jobs import kinds
from backend.jobs.kinds import JobKind, get_kind, kind_names, register_kind, validate_config
from backend.jobs.sleep import SleepConfig
from backend.jobs.spec import JobSpec, JobState, JobStatus, Resources
from backend.jobs.worker import WorkerConfig

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3),
    max_leaves=8,
)


@given(
    config=st.dictionaries(st.text(max_size=6), json_values, max_size=4),
    priority=st.integers(-100, 100),
    cpus=st.floats(0, 64), gpus=st.floats(0, 8),
    attempts=st.integers(1, 10),
)
def test_job_spec_json_round_trip(config, priority, cpus, gpus, attempts):
    spec = JobSpec("sleep", config, priority, Resources(num_cpus=cpus, num_gpus=gpus), attempts)
    assert JobSpec.from_json(spec.to_json()) == spec


def test_job_status_json_round_trip():
    status = JobStatus(id=3, kind="sleep", state=JobState.RUNNING, progress=0.25, message="step 1/4",
                       created=1.0, started=2.0, finished=None, artifacts=("runs/job-000003/x.json",), step=1,
                       attempts=2, worker="host:1:abc", heartbeat=2.5, result=None, config={"steps": 4},
                       resources=Resources(num_gpus=1))
    again = JobStatus.from_json(status.to_json())
    assert again == status
    assert again.state is JobState.RUNNING and not again.done


@pytest.mark.parametrize("kwargs, field", [
    ({"kind": ""}, "kind"),
    ({"priority": 1.5}, "priority"),
    ({"config": [1]}, "config"),
    ({"config": {"x": float("nan")}}, "config"),
    ({"max_attempts": 0}, "max_attempts"),
    ({"resources": {"num_gpus": -1}}, "num_gpus"),
    ({"resources": {"gpus": 1}}, "gpus"),
])
def test_job_spec_rejects_bad_fields_by_name(kwargs, field):
    with pytest.raises(ValueError, match=field):
        JobSpec(**{"kind": "sleep", **kwargs})


def test_sleep_config_round_trip_and_validation():
    config = SleepConfig(seconds=0.5, steps=3, crash_at_step=1, crash="kill", crash_on_attempts=[1])
    assert SleepConfig.from_dict(config.to_dict()) == config
    for bad, field in [({"seconds": -1}, "seconds"), ({"steps": 0}, "steps"), ({"crash": "boom"}, "crash"),
                       ({"fail_at_step": -2}, "fail_at_step"), ({"crash_on_attempts": [0]}, "crash_on_attempts"),
                       ({"nope": 1}, "nope")]:
        with pytest.raises(ValueError, match=field):
            SleepConfig.from_dict(bad)


def test_worker_config_round_trip_and_validation():
    config = WorkerConfig(workspace="w", concurrency=3, heartbeat_timeout=10, executor="ray", ray_address="auto")
    assert WorkerConfig.from_dict(config.to_dict()) == config
    assert config.heartbeat_interval <= config.heartbeat_timeout / 4
    for bad, field in [({"concurrency": 0}, "concurrency"), ({"heartbeat_timeout": 0.1}, "heartbeat_timeout"),
                       ({"executor": "k8s"}, "executor"), ({"ray_address": "auto"}, "ray_address"),
                       ({"poll_interval": 100}, "poll_interval")]:
        with pytest.raises(ValueError, match=field):
            WorkerConfig(**bad)


def test_validate_config_fills_defaults_and_names_bad_fields():
    assert validate_config("sleep", {"seconds": 2}) == {**dataclasses.asdict(SleepConfig()), "seconds": 2}
    with pytest.raises(ConfigError, match="steps"):
        validate_config("sleep", {"steps": "many"})
    with pytest.raises(ConfigError, match="unknown field.*secs"):
        validate_config("sleep", {"secs": 1})
    with pytest.raises(ConfigError, match="unknown job kind 'finetune-typo'.*sleep"):
        validate_config("finetune-typo", {})


def test_registry_is_lazy_and_refuses_silent_replacement(monkeypatch):
    monkeypatch.setattr(kinds, "_REGISTRY", dict(kinds._REGISTRY))
    kind = get_kind("sleep")
    assert kind.resumable and "sleep" in kind_names()
    assert kind.run_function().__name__ == "run_sleep"
    other = JobKind("sleep", "backend.jobs.sleep:SleepConfig", "backend.jobs.sleep:SleepConfig")
    with pytest.raises(JobError, match="already registered"):
        register_kind(other)
    broken = register_kind(JobKind("test-broken", "backend.jobs.no_such_module:Config", "x.y:run"))
    with pytest.raises(JobError, match="cannot import 'backend.jobs.no_such_module'"):
        broken.build_config({})
    with pytest.raises(ValueError, match="dotted path"):
        JobKind("x", "no-colon", "a:b")


def test_queue_and_worker_modules_import_no_heavy_libraries():
    code = ("import sys, backend.jobs, backend.jobs.worker, backend.jobs.process, backend.jobs.__main__; "
            "print(sorted(m for m in ('torch', 'numpy', 'ray', 'transformers') if m in sys.modules))")
    env = {**os.environ, "PYTHONPATH": str(Path(backend.__file__).resolve().parent.parent)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"

"""Suite cells as `experiment_cell` jobs: through 2 real local workers (one killed mid-suite) and through a local
Ray, the tables equal the in-process run's; no cell is lost and none is computed twice."""

from __future__ import annotations

import json
import os
import shutil
import signal
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest

from backend.errors import ConfigError
from backend.jobs import JobQueue
from backend.jobs.kinds import validate_config
from backend.training.experiments import SUITES, base_identity, run_suite, suite_cells
from backend.jobs.suite_driver import DriverConfig, run_suite_jobs

# the smoke suite at its smallest: zero-shot, repsam, repsam-rgb on the toy domain, one seed, one step
TINY = replace(SUITES["smoke"], name="tiny", main_methods=("zero-shot",), steps=1, max_train_frames=2,
               max_eval_frames=1, cka_images=2)


def _comparable(tables: dict) -> dict:
    """The tables without wall-clock figures (the only thing allowed to differ between executors)."""
    text = json.dumps(tables, sort_keys=True)
    data = json.loads(text)

    def strip(x):
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if k != "seconds_per_cell"}
        if isinstance(x, list):
            return [strip(v) for v in x]
        return x

    return strip(data)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The in-process run of TINY (the path the jobs must reproduce)."""
    out = tmp_path_factory.mktemp("ref")
    tables = run_suite(TINY, out=out, threads=1, log=lambda _: None)
    return out, tables


def _seeded(reference, dest: Path) -> Path:
    """A fresh suite folder holding only the reference's cached CKA plans (the cells must all run again)."""
    shutil.copytree(reference[0] / "cka", dest / "cka")
    return dest


def test_cell_config_is_validated_at_submit(tmp_path):
    from dataclasses import asdict

    good = {"suite": asdict(TINY), "variant": "repsam", "domain": "toy", "seed": 42, "out": str(tmp_path),
            "base": base_identity(TINY)}
    assert validate_config("experiment_cell", good)["device"] is None
    for bad, field in (({"variant": "nope"}, "variant"), ({"seed": 7}, "seed"), ({"domain": "ocid"}, "domain"),
                       ({"device": "gpu0"}, "device"), ({"threads": 0}, "threads")):
        with pytest.raises(ConfigError, match=field):
            validate_config("experiment_cell", {**good, **bad})


def test_device_plumbing_on_cpu(tmp_path):
    from backend.training.cell_job import device_settings

    assert device_settings("cpu") == device_settings(None, cuda_available=False)
    cpu = device_settings("cpu")
    assert cpu.device == "cpu" and not cpu.autocast_bf16 and not cpu.pin_memory
    gpu = device_settings("cuda:1", cuda_available=True)
    assert gpu.device == "cuda:1" and gpu.autocast_bf16 and gpu.pin_memory
    assert device_settings(None, cuda_available=True).device == "cuda"
    assert DriverConfig(device="cuda", threads=4).resources() == {"num_cpus": 4.0, "num_gpus": 1.0}
    assert DriverConfig(device="cpu").resources() == {"num_cpus": 1.0, "num_gpus": 0.0}
    with pytest.raises(ConfigError, match="ray_address"):
        DriverConfig(ray_address="auto")


def _kill_a_worker_mid_cell(workspace: Path, killed: list, stop: threading.Event) -> None:
    """Wait for a cell that is training (past its first progress report) and SIGKILL the worker running it."""
    with JobQueue(workspace) as q:
        while not stop.is_set():
            for st in q.list(states=["running"], kind="experiment_cell"):
                if st.config["variant"] != "zero-shot" and st.worker and st.progress > 0:
                    os.kill(int(st.worker.split(":")[1]), signal.SIGKILL)
                    killed.append(st.id)
                    return
            time.sleep(0.05)


def test_two_local_workers_one_killed_mid_suite(reference, tmp_path):
    out = _seeded(reference, tmp_path / "out")
    ws = tmp_path / "ws"
    killed: list[int] = []
    stop = threading.Event()
    killer = threading.Thread(target=_kill_a_worker_mid_cell, args=(ws, killed, stop), daemon=True)
    killer.start()
    lines: list[str] = []
    try:
        res = run_suite_jobs(TINY, out=out, driver=DriverConfig(workspace=str(ws), workers=2, heartbeat_timeout=2.0,
                                                                poll_interval=0.1, timeout_s=240), log=lines.append)
    finally:
        stop.set()
    assert killed, "no worker was killed mid-cell: the test did not test anything"
    assert res.failed == [] and res.skipped == 0 and len(res.submitted) == len(suite_cells(TINY)) == 3
    assert _comparable(res.tables) == _comparable(reference[1])
    with JobQueue(ws) as q:
        jobs = q.list(kind="experiment_cell")
        assert len(jobs) == 3 and {j.state.value for j in jobs} == {"succeeded"}  # one job per cell, none lost
        by_id = {j.id: j for j in jobs}
        assert by_id[killed[0]].attempts == 2 and "re-queued" in "\n".join(q.log_tail(killed[0], lines=400))
        written = sum("\n".join(q.log_tail(j.id, lines=400)).count("cell written:") for j in jobs)
    assert written == 3  # each cell computed to the end exactly once (the killed attempt never wrote its cell)
    assert any("starting a replacement" in ln for ln in lines) and any("3/3 cells done" in ln for ln in lines)
    assert sorted(p.name for p in (out / "cells").glob("*.json")) == \
        sorted(p.name for p in (reference[0] / "cells").glob("*.json"))

    # resuming a finished suite submits nothing and starts no worker
    again = run_suite_jobs(TINY, out=out, driver=DriverConfig(workspace=str(ws), workers=2), log=lines.append)
    assert again.submitted == [] and again.adopted == [] and again.skipped == 3


@pytest.mark.ray
def test_local_ray_gives_the_same_tables(reference, tmp_path):
    os.environ.setdefault("RAY_ENABLE_UV_RUN_RUNTIME_ENV", "0")
    ray = pytest.importorskip("ray", reason="the optional 'ray' extra is not installed")
    import backend

    root = str(Path(backend.__file__).resolve().parent.parent)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False,
             runtime_env={"env_vars": {"PYTHONPATH": root, "RAY_ENABLE_UV_RUN_RUNTIME_ENV": "0",
                                       "OMP_NUM_THREADS": "1"}})
    try:
        out = _seeded(reference, tmp_path / "out")
        res = run_suite_jobs(TINY, out=out, driver=DriverConfig(workspace=str(tmp_path / "ws"), workers=2,
                                                                executor="ray", poll_interval=0.1, timeout_s=240),
                             log=lambda _: None)
    finally:
        ray.shutdown()
    assert res.failed == [] and len(res.submitted) == 3
    assert _comparable(res.tables) == _comparable(reference[1])
    with JobQueue(tmp_path / "ws") as q:
        assert all("on Ray node" in "\n".join(q.log_tail(j.id)) for j in q.list(kind="experiment_cell"))

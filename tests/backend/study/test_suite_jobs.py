"""Suite cells as `experiment_cell` jobs, on the path a cluster user takes: the paper suite (smoke-sized: one seed,
one step, a random tiny model) on a WISDOM fixture in its real layout. Through 2 real local workers (one SIGKILLed
mid-cell) and through a local Ray, the tables equal the in-process run's; no cell is lost and none runs twice."""

from __future__ import annotations

import json
import os
import shutil
import signal
import threading
import time
from dataclasses import asdict
from pathlib import Path

import pytest

from backend.errors import ConfigError
from backend.jobs import JobQueue
from backend.jobs.kinds import validate_config
from backend.jobs.suite_driver import DriverConfig
from backend.study.cell_config import ExperimentCellConfig
from backend.jobs.suite_driver import main as driver_main
from backend.study.suite import SUITES
from backend.study.experiments import main as experiments_main
from tests.fixtures.datasets import make_wisdom

N_CELLS = 2  # repsam and repsam-rgb on WISDOM, seed 42 (no baseline rows: "--methods repsam")


def _argv(data: Path, out: Path, *extra: str) -> list[str]:
    return ["--suite", "paper", "--data-root", str(data), "--model", "sam-tiny", "--weights", "random",
            "--allow-missing", "--methods", "repsam", "--no-ablations", "--seeds", "42", "--steps", "1",
            "--cka-images", "3", "--batch-images", "1", "--image-size", "128", "--threads", "1", "--device", "cpu", "--out", str(out), *extra]


def _tables(out: Path) -> dict:
    """tables.json without wall-clock figures (the only thing allowed to differ between executors)."""
    def strip(x):
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if k != "seconds_per_cell"}
        return [strip(v) for v in x] if isinstance(x, list) else x

    return strip(json.loads((out / "tables.json").read_text()))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """Data root with a WISDOM fixture, and the in-process run of the suite on it (what the jobs must reproduce)."""
    root = tmp_path_factory.mktemp("paper")
    make_wisdom(root / "data" / "WISDOM")
    assert experiments_main(_argv(root / "data", root / "ref")) == 0
    assert len(list((root / "ref" / "cells").glob("*.json"))) == N_CELLS
    return root


def _fresh_out(reference: Path, name: str) -> Path:
    """A suite folder holding only the reference's cached CKA plans (every cell must run again)."""
    out = reference / name
    shutil.copytree(reference / "ref" / "cka", out / "cka")
    return out


def test_cell_config_is_validated_at_submit(tmp_path):
    good = {"suite": asdict(SUITES["smoke"]), "variant": "repsam", "domain": "toy", "seed": 42, "out": str(tmp_path),
            "base": "sam-tiny@random"}
    assert validate_config("experiment_cell", good)["device"] is None
    cfg = ExperimentCellConfig.from_dict(good)
    assert ExperimentCellConfig.from_json(cfg.to_json()) == cfg and cfg.key == (str(tmp_path), "repsam", "toy", 42)
    for bad, field in (({"variant": "nope"}, "variant"), ({"seed": 7}, "seed"), ({"domain": "ocid"}, "domain"),
                       ({"device": "gpu0"}, "device"), ({"threads": 0}, "threads"), ({"base": ""}, "base")):
        with pytest.raises(ConfigError, match=field):
            validate_config("experiment_cell", {**good, **bad})
    plans = {k: good[k] for k in ("suite", "domain", "out", "base")}
    assert validate_config("experiment_plans", plans)["threads"] is None
    with pytest.raises(ConfigError, match="domain"):
        validate_config("experiment_plans", {**plans, "domain": "ocid"})
    assert validate_config("experiment_plans", {**plans, "device": "cuda:0"})["device"] == "cuda:0"
    with pytest.raises(ConfigError, match="device"):
        validate_config("experiment_plans", {**plans, "device": "gpu"})
    lr = {**plans, "method": "repsam", "lr": 1e-4, "control_lr": 3e-4}
    smoke_lr = {**lr, "suite": {**asdict(SUITES["smoke"]), "lr_grid": [1e-4, 1e-3]}}
    assert validate_config("experiment_lr", smoke_lr)["lr"] == 1e-4
    for bad, field in (({"method": "vera"}, "method"), ({"lr": 3e-4}, "lr"), ({"control_lr": 2.0}, "control_lr"),
                       ({"domain": "ocid"}, "domain")):
        with pytest.raises(ConfigError, match=field):
            validate_config("experiment_lr", {**smoke_lr, **bad})


def test_a_gpu_cka_job_on_a_node_without_cuda_says_so(tmp_path):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this node has CUDA")
    from backend.study.cell_config import ExperimentPlansConfig
    from backend.study.cell_job import run_experiment_plans

    cfg = ExperimentPlansConfig(suite=asdict(SUITES["smoke"]), domain="toy", out=str(tmp_path), base="b",
                                device="cuda")
    ctx = type("Ctx", (), {"progress": lambda self, *a, **k: None, "log": lambda self, *a: None})()
    with pytest.raises(ConfigError, match="has no CUDA"):
        run_experiment_plans(cfg, ctx)


def test_device_plumbing_on_cpu():
    from backend.study.cell_job import device_settings

    cpu = device_settings("cpu")
    assert cpu == device_settings(None, cuda_available=False)
    assert cpu.device == "cpu" and not cpu.autocast_bf16 and not cpu.pin_memory
    gpu = device_settings("cuda:1", cuda_available=True)
    assert gpu.device == "cuda:1" and gpu.autocast_bf16 and gpu.pin_memory
    assert device_settings(None, cuda_available=True).device == "cuda"
    assert DriverConfig(device="cuda", threads=4).resources() == {"num_cpus": 4.0, "num_gpus": 1.0}
    assert DriverConfig(device="cpu").resources() == {"num_cpus": 1.0, "num_gpus": 0.0}
    with pytest.raises(ConfigError, match="ray_address"):
        DriverConfig(ray_address="auto")


def test_queue_runs_are_handed_to_the_jobs_layer_with_the_same_arguments(tmp_path, capfd):
    rc = experiments_main(["--suite", "paper", "--data-root", str(tmp_path / "nowhere"), "--weights", "random",
                           "--workers", "2", "--workspace", str(tmp_path / "ws")])
    assert rc == 2 and "is not a folder" in capfd.readouterr().err  # reported by python -m backend.jobs.suite_driver


def _kill_a_worker_mid_cell(workspace: Path, killed: list, stop: threading.Event) -> None:
    """Wait for a cell that is training (past its first progress report) and SIGKILL the worker running it."""
    while not stop.is_set() and not (workspace / "jobs.sqlite3").exists():
        time.sleep(0.05)
    with JobQueue(workspace) as q:
        while not stop.is_set():
            for st in q.list(states=["running"], kind="experiment_cell"):
                if st.worker and st.progress > 0:
                    os.kill(int(st.worker.split(":")[1]), signal.SIGKILL)
                    killed.append(st.id)
                    return
            time.sleep(0.05)


def test_two_local_workers_one_killed_mid_suite(reference, capfd):
    out, ws = _fresh_out(reference, "local"), reference / "ws-local"
    killed: list[int] = []
    stop = threading.Event()
    killer = threading.Thread(target=_kill_a_worker_mid_cell, args=(ws, killed, stop), daemon=True)
    killer.start()
    try:
        rc = driver_main(_argv(reference / "data", out, "--workers", "2", "--workspace", str(ws),
                               "--heartbeat-timeout", "2"))
    finally:
        stop.set()
    printed = capfd.readouterr().out
    assert rc == 0, printed
    assert killed, "no worker was killed mid-cell: the test did not test anything"
    assert _tables(out) == _tables(reference / "ref")
    with JobQueue(ws) as q:
        jobs = q.list(kind="experiment_cell")
        assert len(jobs) == N_CELLS and {j.state.value for j in jobs} == {"succeeded"}  # one job per cell, none lost
        assert {j.id: j for j in jobs}[killed[0]].attempts == 2
        log = "\n".join(q.log_tail(killed[0], lines=400))
        assert "attempt 1 of kind 'experiment_cell'" in log and "attempt 2" in log  # the second attempt resumed it
        written = sum("\n".join(q.log_tail(j.id, lines=400)).count("cell written:") for j in jobs)
    assert written == N_CELLS  # each cell computed to its end exactly once (the killed attempt never wrote its cell)
    assert "starting a replacement" in printed and f"{N_CELLS}/{N_CELLS} cells done" in printed
    assert sorted(p.name for p in (out / "cells").glob("*.json")) == \
        sorted(p.name for p in (reference / "ref" / "cells").glob("*.json"))

    # run again: every cell is current, nothing is submitted and no worker starts
    assert driver_main(_argv(reference / "data", out, "--workers", "2", "--workspace", str(ws))) == 0
    assert f"{N_CELLS} cell(s) already done, 0 submitted" in capfd.readouterr().out


@pytest.mark.ray
def test_local_ray_gives_the_same_tables(reference, capfd):
    os.environ.setdefault("RAY_ENABLE_UV_RUN_RUNTIME_ENV", "0")
    ray = pytest.importorskip("ray", reason="the optional 'ray' extra is not installed")
    import backend

    root = str(Path(backend.__file__).resolve().parent.parent)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False,
             runtime_env={"env_vars": {"PYTHONPATH": root, "RAY_ENABLE_UV_RUN_RUNTIME_ENV": "0", "OMP_NUM_THREADS": "1"}})
    out, ws = reference / "ray", reference / "ws-ray"  # nothing cached: the CKA plans run as a job too
    try:
        rc = driver_main(_argv(reference / "data", out, "--executor", "ray", "--workers", "2", "--workspace", str(ws)))
    finally:
        ray.shutdown()
    assert rc == 0, capfd.readouterr()
    assert _tables(out) == _tables(reference / "ref")
    with JobQueue(ws) as q:
        jobs = q.list(kind="experiment_cell")
        assert len(jobs) == N_CELLS and all("on Ray node" in "\n".join(q.log_tail(j.id)) for j in jobs)
        [plans] = q.list(kind="experiment_plans")
        assert plans.state.value == "succeeded" and plans.config["domain"] == "WISDOM"
    ours, ref = (json.loads((o / "cka" / "WISDOM.json").read_text()) for o in (out, reference / "ref"))
    assert ours["rho"] == ref["rho"] and ours["plans"] == ref["plans"]


def test_the_lr_stage_runs_as_jobs_in_two_waves_and_chooses_what_the_in_process_stage_chooses(tmp_path, capfd):
    """The smoke suite with an lr grid: the positive control's trials, then RepSAM's at the control's decoder rate,
    each an `experiment_lr` job on 2 real local workers; lr.json and every trial's score equal the in-process run's."""
    argv = ["--suite", "smoke", "--methods", "zero-shot,decoder-only", "--no-ablations", "--lr-grid", "1e-4,1e-3",
            "--steps", "1", "--threads", "1", "--device", "cpu", "--stop-after", "lr"]
    assert experiments_main([*argv, "--out", str(tmp_path / "ref")]) == 0
    assert "stopped after the lr stage" in capfd.readouterr().out
    ref = json.loads((tmp_path / "ref" / "lr.json").read_text())
    assert not list((tmp_path / "ref").glob("cells/*.json")) and not (tmp_path / "ref" / "tables.json").exists()
    ws = tmp_path / "ws"
    assert driver_main([*argv, "--out", str(tmp_path / "jobs"), "--workers", "2", "--workspace", str(ws)]) == 0
    got = json.loads((tmp_path / "jobs" / "lr.json").read_text())
    assert got["methods"] == ref["methods"] and set(got["methods"]) == {"decoder-only", "repsam"}
    with JobQueue(ws) as q:
        jobs = sorted(q.list(kind="experiment_lr"), key=lambda j: j.id)
    assert len(jobs) == 4 and {j.state.value for j in jobs} == {"succeeded"}
    assert [j.config["method"] for j in jobs] == ["decoder-only"] * 2 + ["repsam"] * 2  # the control's wave first
    control = ref["methods"]["decoder-only"]["lr"]
    assert {j.config["control_lr"] for j in jobs[2:]} == {control}  # RepSAM's decoder at the control's choice
    for name in sorted(p.name for p in (tmp_path / "ref" / "lr").glob("*.json")):
        a, b = (json.loads((tmp_path / d / "lr" / name).read_text()) for d in ("ref", "jobs"))
        assert a["val_point_miou"] == pytest.approx(b["val_point_miou"], abs=1e-6) and a["config"] == b["config"]
    printed = capfd.readouterr().out
    assert printed.count("smoke: 2 learning-rate trial(s) as jobs") == 2  # two waves of 2
    assert "stopped after the lr stage" in printed and not list((tmp_path / "jobs").glob("cells/*.json"))
    with JobQueue(ws) as q:
        assert not q.list(kind="experiment_cell")  # --stop-after lr: no cell was submitted
    # run again: every trial is current, no lr job is submitted
    assert driver_main([*argv, "--out", str(tmp_path / "jobs"), "--workers", "2", "--workspace", str(ws)]) == 0
    with JobQueue(ws) as q:
        assert len(q.list(kind="experiment_lr")) == 4
    assert "learning-rate trial(s) as jobs" not in capfd.readouterr().out


def test_stop_after_plans_writes_the_cka_plans_and_nothing_after_them(tmp_path, capsys):
    argv = ["--suite", "smoke", "--lr-grid", "1e-4,1e-3", "--steps", "1", "--threads", "1", "--device", "cpu",
            "--out", str(tmp_path / "s")]
    assert experiments_main([*argv, "--stop-after", "plans"]) == 0
    assert "stopped after the plans stage" in capsys.readouterr().out
    assert list((tmp_path / "s" / "cka").glob("*.json")) and not (tmp_path / "s" / "lr.json").exists()
    assert not list((tmp_path / "s").glob("cells/*.json")) and not (tmp_path / "s" / "tables.json").exists()
    with pytest.raises(SystemExit):  # an unknown stage is refused by the parser, before anything runs
        experiments_main([*argv, "--stop-after", "cells"])
    assert "invalid choice: 'cells'" in capsys.readouterr().err


def test_tables_only_rewrites_the_tables_from_the_cells_and_trains_nothing(reference, tmp_path, capsys):
    out = tmp_path / "copy"
    shutil.copytree(reference / "ref", out)
    (out / "tables.json").unlink()
    (out / "tables.md").unlink()
    cells_before = sorted((p.name, p.stat().st_mtime_ns) for p in (out / "cells").glob("*.json"))
    assert experiments_main([*_argv(reference / "data", out), "--tables-only"]) == 0
    assert _tables(out) == _tables(reference / "ref") and (out / "tables.md").exists()
    assert sorted((p.name, p.stat().st_mtime_ns) for p in (out / "cells").glob("*.json")) == cells_before
    # a folder where no suite ran: a clear error, nothing written
    assert experiments_main([*_argv(reference / "data", tmp_path / "empty"), "--tables-only"]) == 2
    assert "holds no suite.json" in capsys.readouterr().err and not (tmp_path / "empty" / "tables.json").exists()

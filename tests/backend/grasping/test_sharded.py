"""Grasp trials as `grasp_shard` jobs (one per model x seed) on 2 real local workers: the same records and table as
the in-process runner; a finished evaluation submits nothing again."""

from __future__ import annotations

import dataclasses
import json

import pytest

from backend.errors import ConfigError
from backend.grasping.config import GraspEvalConfig
from backend.grasping.runner import run_evaluation
from backend.grasping.shard_config import GraspShardConfig
from backend.grasping.sharded import run_sharded
from backend.jobs import JobQueue
from backend.jobs.kinds import validate_config


def _stable(rec: dict) -> dict:
    """A trial record without its wall-clock timings."""
    return {k: v for k, v in rec.items() if not k.endswith("_s") and k != "timings"}


def test_shard_config_holds_one_model_and_one_seed(fast_cfg):
    two = GraspEvalConfig(models=("oracle", "box-only"), seeds=(5,), trials=1, trial=fast_cfg)
    one = GraspShardConfig(eval=dataclasses.replace(two, models=("oracle",)), out="x")
    assert GraspShardConfig.from_json(one.to_json()) == one
    with pytest.raises(ConfigError, match="one model and one seed"):
        validate_config("grasp_shard", {"eval": two.to_dict(), "out": "x"})


def test_sharded_run_equals_the_in_process_run(tmp_path, fast_cfg):
    cfg = GraspEvalConfig(models=("oracle", "box-only"), scenario="standard", seeds=(5,), trials=2, trial=fast_cfg)
    ref = run_evaluation(cfg, out_dir=tmp_path / "ref", show_bar=False)
    lines: list[str] = []
    rep = run_sharded(cfg, out_dir=tmp_path / "jobs", executor="local", workers=2, workspace=tmp_path / "ws",
                      poll_interval=0.1, timeout_s=240, log=lines.append)
    assert rep.complete and [r.model for r in rep.rows] == [r.model for r in ref.rows]
    for got_row, want_row in zip(rep.rows, ref.rows):  # every metric but the wall-clock time per grasp
        assert json.dumps({k: v for k, v in got_row.per_seed.items() if k != "time_s"}, sort_keys=True) == \
            json.dumps({k: v for k, v in want_row.per_seed.items() if k != "time_s"}, sort_keys=True)  # NaN == NaN
        assert got_row.n_trials == want_row.n_trials and got_row.test == want_row.test
    got = json.loads((tmp_path / "jobs" / "grasping.json").read_text())["records"]
    want = json.loads((tmp_path / "ref" / "grasping.json").read_text())["records"]
    assert [_stable(r) for r in got] == [_stable(r) for r in want]
    with JobQueue(tmp_path / "ws") as q:
        jobs = q.list(kind="grasp_shard")
    assert len(jobs) == 2 and {j.state.value for j in jobs} == {"succeeded"}
    assert len((tmp_path / "jobs" / "trials.jsonl").read_text().splitlines()) == 4  # 2 models x 2 trials, merged once each
    again = run_sharded(cfg, out_dir=tmp_path / "jobs", workspace=tmp_path / "ws", log=lines.append)
    assert again.complete and "2 shard(s) already done, 0 submitted" in lines[-1]


def test_dry_run_estimates_every_shard_from_a_measured_trial(fast_cfg):
    from backend.grasping.estimate import estimate_evaluation, format_grasp_estimate

    cfg = GraspEvalConfig(models=("oracle", "box-only"), scenario="standard", seeds=(5, 6, 7), trials=4, trial=fast_cfg)
    est = estimate_evaluation([cfg], device="cpu", workers=2)
    me = est["measurement"]["scenarios"]["standard"]
    assert me["prepare_s"] > 0 and set(me["trial_s"]) == {"oracle", "box-only"}
    assert [(x["model"], x["seed"]) for x in est["shards"]] == [(m, s) for m in cfg.models for s in cfg.seeds]
    oracle = est["shards"][0]["seconds"]
    assert oracle == pytest.approx(est["measurement"]["load_s"]["oracle"] + 4 * (me["prepare_s"] + me["trial_s"]["oracle"]),
                                   abs=0.1)
    assert est["totals"]["wall_hours"] == pytest.approx(est["totals"]["device_hours"] / 2, abs=1e-3)
    # The pool prepares each (seed, trial) once for both models: cheaper than two shards that each prepare it.
    pool_s = 3 * 4 * (me["prepare_s"] + sum(me["trial_s"].values())) + 2 * sum(est["measurement"]["load_s"].values())
    assert est["totals"]["pool_device_hours"] == pytest.approx(pool_s / 3600, abs=1e-3)
    # compared in seconds: a tiny run rounds both to the same thousandth of an hour
    assert est["totals"]["pool_device_s"] == pytest.approx(pool_s, abs=0.1)
    assert est["totals"]["pool_device_s"] < est["totals"]["device_s"]
    assert "process pool" in format_grasp_estimate(est)
    assert "6 shards (scenario x model x seed), 24 trials" in format_grasp_estimate(est)
    # the CPU it was measured on travels with the numbers (estimates from two machines are not comparable)
    from backend.machine import cpu_name

    assert est["machine"]["cpu"] == cpu_name() and est["machine"]["cpus"] >= 1
    assert cpu_name() in format_grasp_estimate(est).splitlines()[0]


@pytest.mark.parametrize("model, out", [("~root", "ws/shard"), ("oracle", "elsewhere/shard"),
                                        ("../outside.safetensors", "ws/shard")])
def test_a_shard_reads_models_and_writes_only_inside_the_workers_roots(tmp_path, monkeypatch, model, out):
    """Issue 35: a grasp shard's model path and out folder are checked against the worker's roots first."""
    from backend.errors import PathOutsideRootError
    from backend.grasping.sharded import run_shard
    from backend.jobs.context import JobContext

    (tmp_path / "ws").mkdir()
    monkeypatch.chdir(tmp_path / "ws")
    (tmp_path / "outside.safetensors").write_bytes(b"")
    cfg = GraspShardConfig(eval=GraspEvalConfig(models=(model,), seeds=(5,), trials=1), out=str(tmp_path / out))
    ctx = JobContext(job_id=1, attempt=1, workspace=tmp_path / "ws", reporter=None)
    with pytest.raises(PathOutsideRootError):
        run_shard(cfg, ctx)
    assert not (tmp_path / out).exists()

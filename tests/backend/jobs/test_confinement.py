"""Nothing a job config says escapes the worker's roots (issue 35, items 1-4 and 8).

Submit-time refusals are checked through the real queue (the CLI's code path); what gets past submit (a row
written straight into SQLite, as an attacker with the database file could) is run by a real worker process,
which must refuse it before writing anything, and a damaged row must fail alone while the queue goes on.
"""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from backend.errors import ConfigError, ModelError, PathOutsideRootError
from backend.jobs.spec import JobState
from backend.models.confine import confine_model
from tests.backend.jobs.test_job_cli import _ENV, _cli
from tests.fixtures.datasets import make_ocid

EVAL_OK = {"models": ["random:sam-tiny"], "dataset": "ocid", "max_frames": 1}
CKA_OK = {"model": "random:sam-tiny", "source": "ocid", "target": "ocid", "n_images": 2, "seeds": 1}


@pytest.mark.parametrize("kind, config, field", [
    ("evaluate", {**EVAL_OK, "name": "../../../../escaped_eval"}, "name"),
    ("evaluate", {**EVAL_OK, "name": "/tmp/escaped_eval"}, "name"),
    ("evaluate", {**EVAL_OK, "name": ".."}, "name"),
    ("cka", {**CKA_OK, "name": "../../escaped_cka"}, "name"),
    ("cka", {**CKA_OK, "name": "a/b"}, "name"),
    ("evaluate", {**EVAL_OK, "data_root": "/", "dataset": "etc"}, "data_root"),
    ("cka", {**CKA_OK, "data_root": "/"}, "data_root"),
    ("evaluate", {**EVAL_OK, "models": "sam-tiny"}, "models"),
    ("evaluate", {**EVAL_OK, "models": []}, "models"),
    ("evaluate", {**EVAL_OK, "max_frames": 1.5}, "max_frames"),
    ("evaluate", {**EVAL_OK, "max_frames": True}, "max_frames"),
    ("evaluate", {**EVAL_OK, "max_frames": 10**12}, "max_frames"),
    ("evaluate", {**EVAL_OK, "dataset": 5}, "dataset"),
    ("evaluate", {**EVAL_OK, "labels": [1]}, "labels"),
    ("cka", {**CKA_OK, "n_images": 10**9}, "n_images"),
    ("cka", {**CKA_OK, "n_images": 2.5}, "n_images"),
    ("cka", {**CKA_OK, "tokens_per_image": 10**12}, "tokens_per_image"),
    ("finetune", {"adapter": {"method": "lora", "rank": 1_000_000}}, "rank"),
    ("finetune", {"adapter": {"method": "lora", "rank": 10**9}}, "rank"),
    ("finetune", {"adapter": {"method": "repsam", "ranks": {"0": 10**7}}}, "ranks"),
])
def test_submit_refuses_escaping_or_absurd_fields_naming_them(queue, kind, config, field):
    with pytest.raises(ConfigError, match=field):
        queue.submit(kind, config)
    assert queue.list() == []  # nothing stored


@pytest.mark.parametrize("config", [[], "x", 3])
def test_a_config_must_be_an_object(queue, config):
    with pytest.raises(ConfigError, match="JSON object"):
        queue.submit("evaluate", config)


def test_cli_submit_of_an_escaping_name_exits_2_without_traceback(workspace):
    out = _cli("submit", "evaluate", "--config", json.dumps({**EVAL_OK, "name": "../../../../escaped_eval"}),
               workspace=workspace)
    assert out.returncode == 2 and "EvaluateJobConfig.name" in out.stderr and "Traceback" not in out.stderr


def test_model_names_without_slash_resolve_under_the_roots_only(tmp_path, monkeypatch):
    ws = tmp_path / "ws"
    ws.mkdir()
    monkeypatch.chdir(tmp_path)
    (tmp_path / "outside.safetensors").write_bytes(b"not in the workspace")
    assert confine_model("sam-tiny", [ws]) == "sam-tiny" and confine_model("random:sam-vit-b", [ws]) == "random:sam-vit-b"
    # a bare file name means <first root>/name, never the current folder
    with pytest.raises(ModelError, match=str(ws.resolve() / "outside.safetensors")):
        confine_model("outside.safetensors", [ws])
    (ws / "inside.safetensors").write_bytes(b"")
    assert confine_model("inside.safetensors", [ws]) == str(ws.resolve() / "inside.safetensors")
    for name in ("~root", "~", "../outside.safetensors", "/etc/passwd", str(tmp_path / "outside.safetensors")):
        with pytest.raises(PathOutsideRootError):
            confine_model(name, [ws])


def test_dataset_paths_resolve_under_the_workers_roots_only(tmp_path, monkeypatch):
    from backend.jobs.context import JobContext

    make_ocid(tmp_path / "datasets" / "ocid", sequences=("ARID20/table/top/seq01",), frames_per_seq=1)
    (tmp_path / "secret").mkdir()
    monkeypatch.chdir(tmp_path)
    ctx = JobContext(job_id=1, attempt=1, workspace=tmp_path / "ws", reporter=None,
                     data_roots=(tmp_path / "datasets",))
    want = (tmp_path / "datasets" / "ocid").resolve()
    assert ctx.dataset_path("ocid") == want and ctx.dataset_path("datasets/ocid") == want  # root- or cwd-relative
    assert ctx.dataset_path(str(want)) == want
    # a bare name means <data root>/name, never the cwd's folder of that name
    assert ctx.dataset_path("secret") == (tmp_path / "datasets" / "secret").resolve()
    for bad in ("../secret", str(tmp_path / "secret"), "~", "/"):
        with pytest.raises(PathOutsideRootError):
            ctx.dataset_path(bad)
    assert ctx.dataset_path("ws", with_workspace=True) == (tmp_path / "ws").resolve()
    with pytest.raises(PathOutsideRootError):
        ctx.out_dir(str(tmp_path / "secret"))
    with pytest.raises(ConfigError):
        ctx.output_path("evaluations", "../../x")


def _raw_config(workspace: Path, job_id: int, text: str) -> None:
    """What an attacker with write access to the database (or a damaged disk) does to a queued row."""
    with sqlite3.connect(workspace / "jobs.sqlite3") as db:
        db.execute("UPDATE jobs SET config = ? WHERE id = ?", (text, job_id))


@pytest.mark.slow
def test_worker_refuses_what_bypassed_submit_and_a_damaged_row_fails_alone(tmp_path, workspace, queue,
                                                                          start_worker, wait_until):
    data = tmp_path / "data"
    make_ocid(data / "ocid", sequences=("ARID20/table/top/seq01",), frames_per_seq=1)
    (tmp_path / "secret").mkdir()
    outside = tmp_path / "escaped_eval"
    from dataclasses import asdict

    from backend.study.suite import SUITES

    plans = {"suite": asdict(SUITES["smoke"]), "domain": "toy", "out": str(workspace / "suite"), "base": "b"}
    ids = {}
    # each row starts valid and is then rewritten in SQLite, as submit would have refused it
    for key, kind, cfg, raw in [
        ("name", "evaluate", EVAL_OK, {**EVAL_OK, "name": "../../escaped_eval"}),
        ("home", "evaluate", EVAL_OK, {**EVAL_OK, "models": ["~root"]}),
        ("bare", "evaluate", EVAL_OK, {**EVAL_OK, "models": ["outside.safetensors"]}),
        ("root", "cka", CKA_OK, {**CKA_OK, "data_root": "/", "source": "etc"}),
        ("dataset", "evaluate", EVAL_OK, {**EVAL_OK, "dataset": str(tmp_path / "secret")}),
        ("suite", "experiment_plans", plans, {**plans, "out": str(tmp_path / "escaped_suite")}),
        ("garbage", "sleep", {"seconds": 0.1, "steps": 1}, None),
    ]:
        ids[key] = queue.submit(kind, cfg)
        _raw_config(workspace, ids[key], json.dumps(raw) if raw is not None else "not json{")
    ids["after"] = queue.submit("sleep", {"seconds": 0.1, "steps": 1})
    # list and status read the damaged row without crashing, and say what is wrong with it
    assert len(queue.list()) == 8
    assert "not a JSON object" in queue.status(ids["garbage"]).error
    out = _cli("list", workspace=workspace)
    assert out.returncode == 0 and "Traceback" not in out.stderr
    start_worker(data_roots=(data,), concurrency=2)
    final = {k: wait_until(lambda j=j: (s := queue.status(j)).done and s, timeout=120, what=f"job {k}")
             for k, j in ids.items()}
    assert final["after"].state is JobState.SUCCEEDED
    assert {k: s.state for k, s in final.items() if k != "after"} == {k: JobState.FAILED for k in ids if k != "after"}
    assert "EvaluateJobConfig.name" in final["name"].error
    assert "PathOutsideRootError" in final["home"].error
    assert "ModelError" in final["bare"].error
    assert str(workspace.resolve()) in final["bare"].error  # looked for under the workspace, not the cwd
    assert "data_root" in final["root"].error
    assert "PathOutsideRootError" in final["dataset"].error
    assert "PathOutsideRootError" in final["suite"].error and "output folder" in final["suite"].error
    assert "damaged" in final["garbage"].error and "resubmit" in final["garbage"].error
    # nothing was written anywhere but the workspace
    assert not outside.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["data", "secret", "ws"]
    assert not (workspace / "evaluations").exists() and not (workspace / "analysis").exists()


@pytest.mark.slow
def test_a_garbage_job_database_is_named_with_what_to_do(tmp_path):
    ws = tmp_path / "ws"
    ws.mkdir()
    (ws / "jobs.sqlite3").write_bytes(b"garbage " * 512)
    out = _cli("list", workspace=ws)
    assert out.returncode == 2 and "jobs.sqlite3" in out.stderr and "move it away" in out.stderr
    assert "Traceback" not in out.stderr
    app = Path(__file__).resolve().parents[3] / "app.py"
    out = subprocess.run([sys.executable, str(app), "--workspace", str(ws), "--data-root", str(tmp_path / "d"),
                          "--no-demo", "--no-warm-start", "--no-worker", "--port", "0"],
                         capture_output=True, text=True, env=_ENV, timeout=120)
    assert out.returncode == 2 and "jobs.sqlite3" in out.stderr and "Traceback" not in out.stderr


def test_the_engine_checks_what_the_ui_limits_and_lists_only_openable_datasets(tmp_path):
    """Item 10: a websocket client bypassing the form's limits gets the engine's ConfigError (nothing queued); a
    symlinked dataset pointing outside the data root is not listed (so it never becomes the default)."""
    import os

    from backend.api import Engine, EngineConfig

    data, elsewhere = tmp_path / "data", tmp_path / "elsewhere"
    make_ocid(data / "ocid", sequences=("ARID20/table/top/seq01",), frames_per_seq=1)
    make_ocid(elsewhere / "aaa", sequences=("ARID20/table/top/seq01",), frames_per_seq=1)
    os.symlink(elsewhere / "aaa", data / "aaa")  # sorts first: it would have been the default
    eng = Engine(EngineConfig(data_root=data, workspace=tmp_path / "ws", models=("random:sam-tiny",)))
    try:
        with pytest.raises(ConfigError, match="n_images"):
            eng.submit_job("cka", {**CKA_OK, "n_images": 10**9})
        with pytest.raises(ConfigError, match="max_frames"):
            eng.submit_job("evaluate", {**EVAL_OK, "max_frames": 10**12})
        with pytest.raises(ConfigError, match="JSON object"):
            eng.submit_job("evaluate", [])
        assert eng.jobs() == []
        assert [d.name for d in eng.list_datasets()] == ["ocid"]
    finally:
        eng.close()

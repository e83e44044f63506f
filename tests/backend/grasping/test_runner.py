"""The runner with real worker code: records, resume after an interruption, the report, and the job kind."""

from __future__ import annotations

import dataclasses
import json

from backend.grasping.config import GraspEvalConfig
from backend.grasping.runner import config_fingerprint, run_evaluation


def _lines(path):
    return [l for l in path.read_text().splitlines() if l.strip()]


def test_run_resume_and_extend(tmp_path, fast_cfg):
    cfg = GraspEvalConfig(models=("oracle", "box-only"), scenario="standard", seeds=(5,), trials=1, trial=fast_cfg)
    seen = []
    rep = run_evaluation(cfg, out_dir=tmp_path, show_bar=False, progress=lambda d, t, m: seen.append((d, t)))
    jsonl = tmp_path / "trials.jsonl"
    assert len(_lines(jsonl)) == 2 and seen == [(1, 2), (2, 2)]
    assert rep.complete and [r.model for r in rep.rows] == ["oracle", "box-only"]
    recs = [json.loads(l) for l in _lines(jsonl)]
    assert {r["model"] for r in recs} == {"oracle", "box-only"}
    assert all(r["fingerprint"] == config_fingerprint(fast_cfg) for r in recs)
    assert recs[0]["target"] == recs[1]["target"]  # same scene and target for both rows
    data = json.loads((tmp_path / "grasping.json").read_text())
    assert len(data["records"]) == 2 and data["scenario"] == "standard"
    assert "oracle (reference)" in (tmp_path / "grasping.md").read_text()

    # A crash mid-write leaves a torn line; a resumed run skips finished trials and ignores the torn line.
    with open(jsonl, "a") as fh:
        fh.write('{"model": "oracle", "seed": 5, "tri')
    seen.clear()
    run_evaluation(cfg, out_dir=tmp_path, show_bar=False, progress=lambda d, t, m: seen.append((d, t)))
    assert seen == [] and len(_lines(jsonl)) == 3  # 2 records + the torn line, now ended

    # Changing the trial settings does not reuse records made under other settings.
    other = dataclasses.replace(cfg, models=("oracle",), trial=dataclasses.replace(fast_cfg, max_regrasps=0))
    rep2 = run_evaluation(other, out_dir=tmp_path, show_bar=False)
    assert rep2.complete and rep2.row("oracle").n_trials == 1
    assert len(_lines(jsonl)) == 4


def test_records_of_an_older_trial_protocol_are_run_again(tmp_path, fast_cfg, monkeypatch):
    """A reference row's identity is its bare name, so only the protocol version in the fingerprint tells its
    records made by older trial code (without the outline outcomes) from current ones."""
    import backend.grasping.runner as runner

    cfg = GraspEvalConfig(models=("oracle",), scenario="standard", seeds=(5,), trials=1, trial=fast_cfg)
    monkeypatch.setattr(runner, "TRIAL_PROTOCOL", runner.TRIAL_PROTOCOL - 1)
    old_fp = config_fingerprint(fast_cfg)
    run_evaluation(cfg, out_dir=tmp_path, show_bar=False)
    monkeypatch.undo()
    assert config_fingerprint(fast_cfg) != old_fp
    seen = []
    rep = run_evaluation(cfg, out_dir=tmp_path, show_bar=False, progress=lambda d, t, m: seen.append(m))
    assert len(seen) == 1 and rep.row("oracle").n_trials == 1  # run again, not reused
    recs = [json.loads(l) for l in _lines(tmp_path / "trials.jsonl")]
    assert [r["fingerprint"] for r in recs] == [old_fp, config_fingerprint(fast_cfg)]


class _Reporter:
    """A real in-memory implementation of backend.jobs.context.Reporter."""

    def __init__(self):
        self.progress_calls, self.logs, self.artifacts = [], [], []

    def progress(self, fraction, step, message):
        self.progress_calls.append(fraction)
        return False  # True would mean "cancel requested"

    def metric(self, name, value, step):
        pass

    def log(self, text):
        self.logs.append(text)

    def artifact(self, relpath):
        self.artifacts.append(relpath)

    def should_stop(self):
        return False


def test_grasp_eval_job_run_function(tmp_path, fast_cfg):
    from backend.grasping.job import run
    from backend.jobs.context import JobContext
    from backend.jobs.kinds import JobKind

    kind = JobKind("grasp_eval", "backend.grasping.config:GraspEvalConfig", "backend.grasping.job:run")
    cfg = kind.build_config({"models": ["oracle"], "scenario": "standard", "seeds": [5], "trials": 1,
                             "trial": fast_cfg.to_dict()})
    rep = _Reporter()
    ctx = JobContext(job_id=3, attempt=1, workspace=tmp_path, reporter=rep)
    result = kind.run_function()(cfg, ctx)
    json.dumps(result)
    assert result["scenario"] == "standard" and result["complete"] and "oracle" in result["success"]
    assert rep.progress_calls[-1] == 1.0
    assert any(a.endswith("grasping/grasping.json") for a in rep.artifacts)
    assert run is kind.run_function()


def test_records_of_other_weights_are_not_reused(tmp_path):
    """Rows are named by model; a re-pretrained sam-tiny or a retrained adapter must not reuse old trials."""
    import torch
    from safetensors.torch import save_file

    from backend.grasping.runner import load_records
    from backend.grasping.segmenters import model_identity

    run = tmp_path / "run"
    (run / "adapter").mkdir(parents=True)
    save_file({"w": torch.zeros(3)}, str(run / "adapter" / "adapter_model.safetensors"))
    (run / "train_log.jsonl").write_text("{}\n")
    first = model_identity(str(run))
    (run / "train_log.jsonl").write_text("{}\n{}\n")  # logs are not weights
    assert model_identity(str(run)) == first
    save_file({"w": torch.ones(3)}, str(run / "adapter" / "adapter_model.safetensors"))
    second = model_identity(str(run))
    assert second != first and second.startswith("dir:sha256:")
    assert model_identity("sam-tiny").startswith("sam-tiny@sha256:")  # the shipped weights
    assert model_identity("oracle") == "oracle"

    jsonl = tmp_path / "trials.jsonl"
    base = {"scenario": "standard", "seed": 1, "trial": 0, "fingerprint": "fp"}
    lines = [dict(base, model="oracle"),  # references are themselves, old records included
             dict(base, model=str(run), model_id=first),  # the adapter before retraining
             dict(base, model="sam-tiny"),  # a record from before identities were written
             dict(base, model="other", model_id="x")]  # a model this run does not list: kept as is
    jsonl.write_text("".join(json.dumps(l) + "\n" for l in lines))
    ids = {"oracle": "oracle", str(run): second, "sam-tiny": model_identity("sam-tiny")}
    got = load_records(jsonl, fingerprint="fp", scenario="standard", identities=ids)
    assert set(k[0] for k in got) == {"oracle", "other"}
    lines[1]["model_id"] = second
    jsonl.write_text("".join(json.dumps(l) + "\n" for l in lines))
    got = load_records(jsonl, fingerprint="fp", scenario="standard", identities=ids)
    assert (str(run), 1, 0) in got

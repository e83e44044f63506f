"""The model catalogue: finished runs are listed, unfinished ones are not, stale shipped adapters are labelled."""

import json

from backend.models.catalog import model_catalog, run_dirs, stale_note
from backend.models.embedded import embedded_metrics
from backend.training.config import FinetuneConfig


def test_only_finished_runs_are_listed(tmp_path):
    done, broken, busy = (tmp_path / "runs" / n for n in ("a", "b", "c"))
    for d in (done, broken, busy):
        d.mkdir(parents=True)
        (d / "config.json").write_text(FinetuneConfig(run_name=d.name).to_json())
    (broken / "config.json").write_text('{"steps": -1}')
    (done / "metrics.json").write_text("{}")
    (broken / "metrics.json").write_text("{}")
    assert run_dirs(tmp_path) == [done, broken]
    # a run whose config cannot be read is skipped, not fatal; a run still training is not offered
    entries = model_catalog(("random:sam-tiny",), tmp_path)
    assert [e.name for e in entries] == ["random:sam-tiny", "run:a"]
    assert entries[1].run_dir == done and entries[1].kind == "run"


def test_stale_note_compares_the_adapters_base_weights_identity(tmp_path):
    from backend.models.identity import base_identity

    adapters = tmp_path / "adapters"
    (adapters / "lora").mkdir(parents=True)
    now_step = (embedded_metrics() or {}).get("step")
    # Same step, other weights (e.g. a re-pretraining that restarted the step count): stale by identity.
    (adapters / "SUMMARY.json").write_text(json.dumps({"weights_step": now_step, "base": "sam-tiny@sha256:00"}))
    note = stale_note(adapters / "lora")
    assert "sam-tiny@sha256:00" in note and "train_shipped_adapters" in note
    (adapters / "SUMMARY.json").write_text(json.dumps({"weights_step": -1, "base": base_identity("sam-tiny", "embedded")}))
    assert stale_note(adapters / "lora") == ""
    # a summary that does not say what it was trained on is never taken for current
    (adapters / "SUMMARY.json").write_text(json.dumps({"weights_step": now_step}))
    assert "does not record the base weights" in stale_note(adapters / "lora")

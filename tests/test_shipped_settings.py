"""scripts/train_shipped_adapters.py takes the study's LoRA / RepSAM settings when the study has written them, and
says where its settings came from otherwise."""

from __future__ import annotations

import json
import pytest

from tests.fixtures.scripts import load_script

@pytest.fixture(scope="module")
def script():
    return load_script("train_shipped_adapters")


def test_the_flags_are_used_without_a_study_settings_file(script, tmp_path):
    s = script.study_settings(tmp_path / "settings.json", steps=77, batch_images=2, lr=2e-4)
    assert s["steps"] == 77 and s["lr"] == {"lora": 2e-4, "repsam": 2e-4} and "flags" in s["source"]


def test_the_study_settings_win_over_the_flags(script, tmp_path):
    path = tmp_path / "settings.json"
    path.write_text(json.dumps({"steps": 120, "batch_images": 1, "lr": {"lora": 3e-4, "repsam": 1e-3}}))
    s = script.study_settings(path, steps=77, batch_images=2, lr=2e-4)
    assert (s["steps"], s["batch_images"], s["lr"]["repsam"], s["decoder_lr"]) == (120, 1, 1e-3, None)
    assert s["source"] == str(path)
    path.write_text(json.dumps({"steps": 120, "batch_images": 1, "lr": {"lora": 3e-4}}))
    with pytest.raises(SystemExit, match="lr.lora / lr.repsam"):
        script.study_settings(path, steps=77, batch_images=2, lr=2e-4)


def test_the_settings_the_study_writes_are_the_ones_the_script_reads(script, tmp_path, monkeypatch):
    """The lr stage's settings.json (with a fake trainer: the choice is the point) feeds the shipped adapters."""
    from dataclasses import replace
    from types import SimpleNamespace

    import backend.study.plans as plans_mod
    import backend.study.stages as study
    import backend.training.trainer as trainer
    from backend.study.suite import SUITES

    def fake_finetune(cfg, **_):
        best = {"decoder-only": 1e-3, "lora": 1e-4}.get(cfg.adapter.method, 3e-4)
        m = 0.5 - abs(cfg.lr - best)
        return SimpleNamespace(metrics={"eval": {"overall": {"point": {"miou": m}, "box": {"miou": m}}}},
                               run_dir=tmp_path / "runs" / cfg.run_name, completed=True)

    monkeypatch.setattr(trainer, "finetune", fake_finetune)
    from tests.backend.study.test_study import PLANS

    monkeypatch.setattr(plans_mod, "domain_plans", lambda *a, **k: PLANS)
    suite = replace(SUITES["smoke"], main_methods=("zero-shot", "decoder-only", "lora"), lr_grid=(1e-4, 3e-4, 1e-3))
    study.select_learning_rates(suite, out=tmp_path / "out", data_root=None, threads=1)
    s = script.study_settings(tmp_path / "out" / "settings.json", steps=77, batch_images=2, lr=2e-4)
    assert s["lr"] == {"lora": 1e-4, "repsam": 3e-4} and s["decoder_lr"] == 1e-3
    assert (s["steps"], s["batch_images"]) == (suite.steps, suite.batch_images)

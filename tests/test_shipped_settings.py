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
    assert (s["steps"], s["batch_images"], s["lr"]["repsam"]) == (120, 1, 1e-3)
    assert s["source"] == str(path)
    path.write_text(json.dumps({"steps": 120, "batch_images": 1, "lr": {"lora": 3e-4}}))
    with pytest.raises(SystemExit, match="lr.lora / lr.repsam"):
        script.study_settings(path, steps=77, batch_images=2, lr=2e-4)

"""Configs validate their fields and round-trip through JSON."""

from __future__ import annotations

import pytest

from backend.errors import ConfigError
from backend.grasping.config import GraspEvalConfig, TrialConfig
from backend.grasping.scenarios import scenario_domain, trial_seed


def test_trial_config_round_trip():
    cfg = TrialConfig(robot="floating", image_width=320, image_height=240, hold_s=1.5, max_regrasps=1)
    assert TrialConfig.from_json(cfg.to_json()) == cfg


def test_eval_config_round_trip_and_comma_lists():
    cfg = GraspEvalConfig(models="oracle, box-only,sam-tiny,runs/lora", scenario="bin", seeds="1,2", trials=3,
                          trial=TrialConfig(robot="floating"))
    assert cfg.models == ("oracle", "box-only", "sam-tiny", "runs/lora")
    assert cfg.seeds == (1, 2)
    assert cfg.baseline == "sam-tiny"
    back = GraspEvalConfig.from_json(cfg.to_json())
    assert back == cfg and isinstance(back.trial, TrialConfig)


@pytest.mark.parametrize("kw, field", [
    ({"scenario": "kitchen"}, "scenario"), ({"models": ""}, "models"), ({"models": "oracle,oracle"}, "models"),
    ({"seeds": "1,1"}, "seeds"), ({"seeds": "a"}, "seeds"), ({"trials": 0}, "trials"), ({"workers": 0}, "workers"),
])
def test_eval_config_errors_name_the_field(kw, field):
    with pytest.raises(ConfigError, match=field):
        GraspEvalConfig(**kw)


@pytest.mark.parametrize("kw, field", [
    ({"robot": "ur5"}, "robot"), ({"max_steps": 0}, "max_steps"), ({"time_step": 0.1}, "time_step"),
    ({"success_height": 0.2}, "success_height"), ({"max_regrasps": -1}, "max_regrasps"),
    ({"image_width": 8}, "image_width"),
])
def test_trial_config_errors_name_the_field(kw, field):
    with pytest.raises(ConfigError, match=field):
        TrialConfig(**kw)


def test_unknown_fields_are_rejected():
    with pytest.raises(ConfigError, match="unknown"):
        GraspEvalConfig.from_dict({"modelz": ["oracle"]})


def test_scenarios_and_seeds():
    for name in ("standard", "transparent", "clutter", "bin"):
        assert scenario_domain(name).name
    assert scenario_domain("bin").support == "bin"
    assert scenario_domain("transparent").transparent_fraction > 0.5
    with pytest.raises(ConfigError, match="scenario"):
        scenario_domain("kitchen")
    assert trial_seed("bin", 1, 2) == trial_seed("bin", 1, 2)
    assert trial_seed("bin", 1, 2) != trial_seed("clutter", 1, 2) != trial_seed("bin", 1, 3)

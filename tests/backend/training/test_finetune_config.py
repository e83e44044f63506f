"""Config dataclasses: JSON round-trip and validation errors that name the field."""

from __future__ import annotations

import pytest

from backend.errors import ConfigError
from backend.training.config import AdapterConfig, DepthConfig, FinetuneConfig, LossConfig, PromptConfig


@pytest.mark.parametrize("cfg", [
    AdapterConfig(), AdapterConfig(method="repsam", ranks={0: 16, 5: 4}), DepthConfig(enabled=True, checkpoint="x"),
    LossConfig(edge_weight=0.0), PromptConfig(box_fraction=1.0),
    FinetuneConfig(dataset="/data/ocid", epochs=3, adapter=AdapterConfig(method="repsam", ranks={1: 8}),
                   depth=DepthConfig(enabled=True)),
], ids=lambda c: type(c).__name__)
def test_json_round_trip(cfg):
    back = type(cfg).from_json(cfg.to_json())
    assert back == cfg and back.to_dict() == cfg.to_dict()


def test_nested_dicts_become_configs_and_ranks_become_ints():
    cfg = FinetuneConfig.from_dict({"adapter": {"method": "repsam", "ranks": {"3": "8"}}, "loss": {"edge_weight": 1}})
    assert isinstance(cfg.adapter, AdapterConfig) and cfg.adapter.ranks == {3: 8}
    assert cfg.loss.edge_weight == 1
    assert cfg.resolved_run_name == "repsam-toy-s42"


@pytest.mark.parametrize("cls,kw,field", [
    (AdapterConfig, {"method": "lorax"}, "method"),
    (AdapterConfig, {"rank": 0}, "rank"),
    (AdapterConfig, {"method": "repsam"}, "ranks"),
    (AdapterConfig, {"targets": ("mlp",)}, "targets"),
    (AdapterConfig, {"adalora_init_r": 2, "adalora_target_r": 4}, "adalora_target_r"),
    (DepthConfig, {"width": 0}, "width"),
    (LossConfig, {"edge_weight": -1}, "edge_weight"),
    (PromptConfig, {"box_fraction": 1.5}, "box_fraction"),
    (FinetuneConfig, {"lr": 2.0}, "lr"),
    (FinetuneConfig, {"steps": 0}, "steps"),
    (FinetuneConfig, {"run_name": "../x"}, "run_name"),
    (FinetuneConfig, {"epochs": 0}, "epochs"),
])
def test_validation_names_the_field(cls, kw, field):
    with pytest.raises(ValueError, match=rf"\.{field}\b") as e:
        cls(**kw)
    assert isinstance(e.value, ConfigError)


def test_unknown_fields_and_bad_json_are_config_errors():
    with pytest.raises(ConfigError, match="unknown field"):
        FinetuneConfig.from_dict({"stepz": 3})
    with pytest.raises(ConfigError, match="not valid JSON"):
        FinetuneConfig.from_json("{")


def test_from_plan_takes_a_rank_plan_or_a_dict():
    from backend.analysis.allocation import plan_ranks
    from backend.models.registry import build_model

    plan = plan_ranks([0.3] * 4 + [0.6] * 4 + [0.9] * 4, "regimes", shapes=build_model("sam-tiny", device="meta"))
    cfg = AdapterConfig.from_plan(plan)
    assert cfg.method == "repsam" and cfg.ranks == {b: (16 if b < 4 else 8 if b < 8 else 4) for b in range(12)}
    assert AdapterConfig.from_plan({"2": 4}).ranks == {2: 4}


def test_config_differences_names_fields_and_ignores_a_path_spelled_two_ways(tmp_path, monkeypatch):
    from backend.training.config import FinetuneConfig, config_differences

    monkeypatch.chdir(tmp_path)
    (tmp_path / "data" / "d").mkdir(parents=True)
    rel = FinetuneConfig(dataset="data/d", steps=3)
    absolute = FinetuneConfig(dataset=str(tmp_path / "data" / "d"), steps=3)
    assert config_differences(rel, absolute) == []  # one folder, two spellings: the same run
    other = FinetuneConfig(dataset="data/e", steps=4, lr=2e-4)
    assert config_differences(rel, other) == ["dataset: 'data/d' -> 'data/e'", "lr: 0.0001 -> 0.0002",
                                              "steps: 3 -> 4"]
    nested = FinetuneConfig(dataset="data/d", steps=3, adapter={"method": "dora", "rank": 2})
    assert any(d.startswith("adapter.method: ") for d in config_differences(rel, nested))

"""Every config on the one idiom (issue 38): a `JsonConfig` whose bad input raises `ConfigError` naming the class,
the field, what was given and what is allowed; and every config JSON written before the change still loads."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from backend.analysis.job_config import CkaJobConfig
from backend.analysis.layer_shift import AnalysisConfig
from backend.api import EngineConfig
from backend.config_json import JsonConfig
from backend.data.recording.config import RecordingConfig
from backend.data.splits import SplitConfig
from backend.data.synthetic.domains import DomainConfig
from backend.data.synthetic.natural import NaturalConfig
from backend.data.synthetic.sensor import SensorConfig
from backend.errors import ConfigError
from backend.evaluation.config import EvaluateJobConfig, EvaluationConfig
from backend.grasping.planner import PlannerConfig
from backend.jobs.sleep import SleepConfig
from backend.jobs.worker import WorkerConfig
from backend.models.everything import EverythingConfig
from backend.models.guided import GuidedRefineConfig
from backend.sequences import FlowConfig, PropagationConfig
from backend.training.config import FinetuneConfig
from repsam_ui.server import StudioConfig

ROOT = Path(__file__).resolve().parents[2]
BEFORE = json.loads((Path(__file__).parent / "configs_before_issue_38.json").read_text())

# class, a valid base (the fields it needs), one bad field and its bad value
BAD = [
    (WorkerConfig, {}, "concurrency", 0), (SleepConfig, {}, "steps", 0),
    (EvaluationConfig, {"models": ("sam-tiny",), "dataset": "d"}, "min_area_px", -1),
    (EvaluateJobConfig, {}, "max_clicks", 0), (GuidedRefineConfig, {}, "eps", 0.0),
    (EverythingConfig, {}, "points_per_side", 0), (SplitConfig, {}, "seed", -1), (RecordingConfig, {}, "every", 0),
    (DomainConfig, {"name": "x"}, "layout", "zip"), (SensorConfig, {}, "rgb_noise", -1.0),
    (NaturalConfig, {}, "supersample", 9), (AnalysisConfig, {}, "batch_size", 0), (CkaJobConfig, {}, "n_images", 1),
    (PropagationConfig, {}, "n_points", 0), (FlowConfig, {}, "levels", 0), (PlannerConfig, {}, "n_angles", 0),
    (EngineConfig, {}, "cache_size", 0), (StudioConfig, {}, "workers", 1), (FinetuneConfig, {}, "steps", 0),
]


@pytest.mark.parametrize("cls, base, name, bad", BAD, ids=[c.__name__ for c, *_ in BAD])
def test_bad_input_is_a_config_error_naming_class_field_value_and_what_is_allowed(cls, base, name, bad):
    assert issubclass(cls, JsonConfig)
    good = cls(**base)
    assert cls.from_json(good.to_json()) == good  # the JSON round trip
    with pytest.raises(ConfigError) as e:
        cls(**{**base, name: bad})
    msg = str(e.value)
    assert f"{cls.__name__}.{name} must" in msg and repr(bad) in msg, msg
    with pytest.raises(ConfigError, match=cls.__name__):  # through JSON too
        cls.from_dict({**good.to_dict(), name: bad})


@pytest.mark.parametrize("cls, base", [(c, b) for c, b, *_ in BAD], ids=[c.__name__ for c, *_ in BAD])
def test_unknown_keys_wrong_types_and_non_objects_are_config_errors(cls, base):
    d = cls(**base).to_dict()
    with pytest.raises(ConfigError, match=rf"{cls.__name__}.*nope"):
        cls.from_dict({**d, "nope": 1})
    with pytest.raises(ConfigError, match=cls.__name__):
        cls.from_json("[1, 2]")
    with pytest.raises(ConfigError, match="not valid JSON"):
        cls.from_json("{")


@pytest.mark.parametrize("cls, d", [(WorkerConfig, {"concurrency": "2"}), (SleepConfig, {"seconds": "1"}),
                                    (SplitConfig, {"train": "0.7"}), (StudioConfig, {"job_poll_s": "fast"}),
                                    (EngineConfig, {"models": "sam-tiny"}), (SensorConfig, {"shadows": "yes"}),
                                    (PropagationConfig, {"flow": 3}), (DomainConfig, {"name": "x", "n_objects": 4})])
def test_a_wrong_type_names_the_field(cls, d):
    with pytest.raises(ConfigError, match=rf"{cls.__name__}\.{next(iter(d if cls is not DomainConfig else ['n']))}"):
        cls.from_dict(d)


CLASSES = {c.__name__: c for c, *_ in BAD}


@pytest.mark.parametrize("name", sorted(k for k in BEFORE if not k.startswith("_")))
def test_json_written_before_the_change_still_loads_to_the_same_dict(name):
    """Every field the old JSON had loads to the same value; a field added since takes its default."""
    text = BEFORE[name]
    cls = CLASSES[name]
    cfg, old = cls.from_json(text), json.loads(text)
    got = cfg.to_dict()
    assert {k: got[k] for k in old} == old
    added = set(got) - set(old)
    assert got == {**cls().to_dict(), **old} if added else got == old


@pytest.mark.parametrize("path", sorted(str(p.relative_to(ROOT)) for p in ROOT.glob(
    "backend/models/weights/adapters/*/config.json")) + sorted(str(p.relative_to(ROOT)) for p in ROOT.glob(
        "bench/results/effort/*/config.json")))
def test_shipped_run_and_evaluation_configs_still_load(path):
    d = json.loads((ROOT / path).read_text())
    cls = FinetuneConfig if "adapters" in path else EvaluationConfig
    cfg = cls.from_dict(d)
    assert cls.from_json(cfg.to_json()) == cfg
    if cls is EvaluationConfig:
        assert cfg.to_dict() == d

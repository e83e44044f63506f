"""Configs of the dataset-level evaluation (light: no torch at import, so submitting an `evaluate` job is fast)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from backend.config_json import JsonConfig, require, require_int, require_str, require_strings
from backend.errors import ConfigError
from backend.paths import check_name

__all__ = ["PROMPT_KINDS", "EvaluationConfig", "EvaluateJobConfig", "MAX_MODELS", "MAX_FRAMES"]

PROMPT_KINDS = ("point", "box", "both", "clicks")  # clicks: the RITM protocol (backend.evaluation.clicks)
MAX_MODELS = 16  # models compared in one evaluation (each is loaded at once)
MAX_FRAMES = 1_000_000  # more frames than any published RGB-D set holds


def _check_fields(c: str, models: object, labels: object, dataset: object, split: object, prompt: object,
                  min_area_px: object, max_frames: object) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The checks both configs share: types, ranges and sizes, each error naming the field; returns the tuples."""
    models = require_strings(models, c, "models", min_items=1, max_items=MAX_MODELS)
    labels = require_strings(labels, c, "labels", max_items=MAX_MODELS) or models
    require_str(dataset, c, "dataset", empty_ok=False)
    require_str(split, c, "split", none_ok=True, max_len=64)
    require(prompt in PROMPT_KINDS, c, "prompt", f"must be one of {PROMPT_KINDS}, got {prompt!r}")
    require_int(min_area_px, c, "min_area_px", lo=1, hi=10**8)
    require_int(max_frames, c, "max_frames", lo=1, hi=MAX_FRAMES, none_ok=True)
    if len(labels) != len(models) or len(set(labels)) != len(labels):
        raise ConfigError(f"{c}.labels must name each model once, got {labels}")
    if len(set(models)) != len(models):
        raise ConfigError(f"{c}.models must be distinct, got {models}")
    return models, labels


def _tuples(cls: type, d: object) -> dict[str, Any]:
    if not isinstance(d, dict):
        raise ConfigError(f"a {cls.__name__} must be a JSON object, got {type(d).__name__}")
    unknown = set(d) - set(cls.__dataclass_fields__)
    if "data_root" in unknown:
        raise ConfigError(f"{cls.__name__} has no data_root: the data root is the worker's setting (--data-root), "
                          "never a job's; give the dataset relative to it")
    if unknown:
        raise ConfigError(f"unknown {cls.__name__} fields {sorted(unknown)}; known: {sorted(cls.__dataclass_fields__)}")
    return {**d, **{k: tuple(d[k]) for k in ("models", "labels") if isinstance(d.get(k), list)}}


@dataclass(frozen=True)
class EvaluationConfig(JsonConfig):
    """One dataset-level evaluation (runtime settings such as the device are kept apart). Each field's help is also
    its `python -m backend.evaluation` flag's."""

    models: tuple[str, ...] = field(metadata={
        "help": "registry name (sam-tiny), fine-tune run folder or checkpoint, compared on the same instances with "
                "the same prompts (repeat to compare models)"})
    dataset: str = field(metadata={"help": "dataset root (any registered layout)"})
    split: str | None = field(default="test", metadata={  # never tune on what you report
        "help": "split to evaluate ('all' for every frame)"})
    prompt: str = field(default="both", metadata={  # point prompts show ambiguity, boxes show boundary quality
        "help": "point, box, both, or clicks: the RITM click protocol (NoC@85/90, mIoU after k clicks)",
        "choices": PROMPT_KINDS})
    min_area_px: int = field(default=64, metadata={  # below this a click is a guess
        "help": "skip instances smaller than this many pixels (too small to prompt meaningfully)"})
    max_frames: int | None = field(default=None, metadata={"help": "evaluate at most this many frames (default: all)"})
    out: str = field(default="sessions/evaluations/latest", metadata={
        "help": "results folder (instances.jsonl, summary.json, config.json)"})
    labels: tuple[str, ...] = field(default=(), metadata={  # shown instead of paths
        "help": "the name records give a model, one per --model in order (repeatable; default: the models)"})
    max_clicks: int = field(default=20, metadata={  # RITM, SimpleClick and SAM's mIoU-vs-clicks figure stop at 20
        "help": "clicks per object of --prompt clicks"})

    def __post_init__(self) -> None:
        models, labels = _check_fields("EvaluationConfig", self.models, self.labels, self.dataset, self.split,
                                       self.prompt, self.min_area_px, self.max_frames)
        require_str(self.out, "EvaluationConfig", "out", empty_ok=False)
        object.__setattr__(self, "models", models)
        object.__setattr__(self, "labels", labels)
        require_int(self.max_clicks, "EvaluationConfig", "max_clicks", lo=1, hi=100)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["models"], d["labels"] = list(self.models), list(self.labels)
        if self.prompt != "clicks":  # only the click protocol uses it (older evaluations' configs lack it)
            d.pop("max_clicks")
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "EvaluationConfig":
        return cls(**_tuples(cls, d))


@dataclass(frozen=True)
class EvaluateJobConfig(JsonConfig):
    """An `evaluate` job: the evaluation of `EvaluationConfig` with its paths confined to the studio's roots.

    Args:
        models, split, prompt, min_area_px, max_frames: as in `EvaluationConfig`.
        dataset: dataset path under the worker's data root (relative to it, or absolute inside it).
        name: folder of the results under <workspace>/evaluations/ (a plain name; derived from the dataset if
            empty).
        labels: the names records give the models (default: `models`).

    The data root is the worker's setting (`--data-root`), never part of the job.
        max_clicks: clicks per object of the "clicks" protocol.
    """

    models: tuple[str, ...] = ("sam-tiny",)
    dataset: str = "demo/transparent"
    split: str | None = "test"
    prompt: str = "both"
    min_area_px: int = 64
    max_frames: int | None = None
    name: str = ""
    labels: tuple[str, ...] = ()
    max_clicks: int = 20

    def __post_init__(self) -> None:
        models, _ = _check_fields("EvaluateJobConfig", self.models, self.labels, self.dataset, self.split,
                                  self.prompt, self.min_area_px, self.max_frames)  # the same validation
        object.__setattr__(self, "models", models)
        object.__setattr__(self, "labels", tuple(self.labels))
        require_int(self.max_clicks, "EvaluateJobConfig", "max_clicks", lo=1, hi=100)
        check_name(self.name, field="EvaluateJobConfig.name")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["models"], d["labels"] = list(self.models), list(self.labels)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "EvaluateJobConfig":
        return cls(**_tuples(cls, d))

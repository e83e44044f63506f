"""Configs of the dataset-level evaluation (light: no torch at import, so submitting an `evaluate` job is fast)."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from backend.errors import ConfigError

__all__ = ["PROMPT_KINDS", "EvaluationConfig", "EvaluateJobConfig"]

PROMPT_KINDS = ("point", "box", "both", "clicks")  # clicks: the RITM protocol (backend.evaluation.clicks)


@dataclass(frozen=True)
class EvaluationConfig:
    """One dataset-level evaluation (runtime settings such as the device are kept apart).

    Args:
        models: registry names (`sam-tiny`), fine-tune run folders or checkpoint paths, compared on the same
            instances with the same prompts.
        dataset: dataset root (any registered layout).
        split: split evaluated (None = every frame).
        prompt: "point", "box", "both" or "clicks" (the RITM click protocol: NoC@85/90, mIoU after k clicks).
        min_area_px: instances smaller than this many pixels are skipped (too small to prompt meaningfully).
        max_frames: evaluate at most this many frames (None = all).
        out: results folder (instances.jsonl, summary.json, config.json).
        labels: the names records give the models (e.g. the studio's `sam-tiny+lora`); default: `models`.
        max_clicks: clicks per object of the "clicks" protocol (ignored by the other prompts).
    """

    models: tuple[str, ...]
    dataset: str
    split: str | None = "test"  # never tune on what you report
    prompt: str = "both"  # point prompts show ambiguity, boxes show boundary quality
    min_area_px: int = 64  # below this a click is a guess
    max_frames: int | None = None  # all
    out: str = "sessions/evaluations/latest"
    labels: tuple[str, ...] = ()  # shown instead of paths
    max_clicks: int = 20  # RITM, SimpleClick and SAM's mIoU-vs-clicks figure all stop at 20

    def __post_init__(self) -> None:
        if not self.models:
            raise ConfigError("EvaluationConfig.models must name at least one model")
        object.__setattr__(self, "models", tuple(str(m) for m in self.models))
        object.__setattr__(self, "labels", tuple(str(m) for m in self.labels) or self.models)
        if len(self.labels) != len(self.models) or len(set(self.labels)) != len(self.labels):
            raise ConfigError(f"EvaluationConfig.labels must name each model once, got {self.labels}")
        if len(set(self.models)) != len(self.models):
            raise ConfigError(f"EvaluationConfig.models must be distinct, got {self.models}")
        if self.prompt not in PROMPT_KINDS:
            raise ConfigError(f"EvaluationConfig.prompt must be one of {PROMPT_KINDS}, got {self.prompt!r}")
        if self.min_area_px < 1:
            raise ConfigError(f"EvaluationConfig.min_area_px must be >= 1, got {self.min_area_px}")
        if self.max_frames is not None and self.max_frames < 1:
            raise ConfigError(f"EvaluationConfig.max_frames must be >= 1 or None, got {self.max_frames}")
        if not 1 <= self.max_clicks <= 100:
            raise ConfigError(f"EvaluationConfig.max_clicks must be in 1..100, got {self.max_clicks}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["models"], d["labels"] = list(self.models), list(self.labels)
        if self.prompt != "clicks":  # only the click protocol uses it (older evaluations' configs lack it)
            d.pop("max_clicks")
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "EvaluationConfig":
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ConfigError(f"unknown EvaluationConfig fields {sorted(unknown)}")
        return cls(**{**d, "models": tuple(d.get("models", ())), "labels": tuple(d.get("labels", ()))})


@dataclass(frozen=True)
class EvaluateJobConfig:
    """An `evaluate` job: the evaluation of `EvaluationConfig` with its paths confined to the studio's roots.

    Args:
        models, split, prompt, min_area_px, max_frames: as in `EvaluationConfig`.
        dataset: dataset path inside `data_root`.
        name: folder of the results under <workspace>/evaluations/ (derived from the dataset if empty).
        data_root: the data root the dataset must lie in (set by the submitter).
        labels: the names records give the models (default: `models`).
        max_clicks: clicks per object of the "clicks" protocol.
    """

    models: tuple[str, ...] = ("sam-tiny",)
    dataset: str = "demo/transparent"
    split: str | None = "test"
    prompt: str = "both"
    min_area_px: int = 64
    max_frames: int | None = None
    name: str = ""
    data_root: str = "datasets"
    labels: tuple[str, ...] = ()
    max_clicks: int = 20

    def __post_init__(self) -> None:
        object.__setattr__(self, "models", tuple(str(m) for m in self.models))
        object.__setattr__(self, "labels", tuple(str(m) for m in self.labels))
        EvaluationConfig(models=self.models, dataset=self.dataset, split=self.split, prompt=self.prompt,
                         min_area_px=self.min_area_px, max_frames=self.max_frames,
                         labels=self.labels, max_clicks=self.max_clicks)  # the same validation

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["models"], d["labels"] = list(self.models), list(self.labels)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "EvaluateJobConfig":
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ConfigError(f"unknown EvaluateJobConfig fields {sorted(unknown)}")
        return cls(**{**d, "models": tuple(d.get("models", ("sam-tiny",))), "labels": tuple(d.get("labels", ()))})

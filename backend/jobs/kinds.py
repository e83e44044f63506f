"""Registry of job kinds: name -> (config dataclass, run function), both named by dotted path.

A kind is registered by the *paths* of its config class and its run function, so that importing the
registry (in the UI process, or in a worker's main loop) imports neither torch nor anything heavy:

- the config class is imported at submit time to validate the config, so it must live in a light module
  (a plain dataclass with `__post_init__` validation; no torch at module level);
- the run function is imported only inside the job's own child process (or Ray task).

Adding a kind is one line in `_BUILTIN_KINDS` below (or a call to `register_kind` in a process that
only submits). A run function has the signature ``run(config, ctx) -> dict`` where `config` is an
instance of the config class and `ctx` a `backend.jobs.context.JobContext`; the returned dict must be
JSON-serialisable and becomes the job's result.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
from dataclasses import dataclass
from typing import Any, Callable

from backend.errors import ConfigError, JobError

__all__ = ["JobKind", "register_kind", "get_kind", "kind_names", "validate_config", "load_object"]


@dataclass(frozen=True)
class JobKind:
    """One registered kind: its name, where its config class and run function live, what it does."""

    name: str  # Name users submit, e.g. "sleep".
    config: str  # "package.module:ConfigClass" (light module: imported at submit time).
    run: str  # "package.module:function" (imported only in the job's child process).
    description: str = ""  # One line shown by `python -m backend.jobs kinds`.
    resumable: bool = False  # True when the run function resumes from ctx.checkpoint_dir after a retry.
    warm: bool = False  # True: its child forks from the worker's forkserver with torch imported (backend.jobs.warm).

    def __post_init__(self) -> None:
        if not self.name or not self.name.replace("_", "").replace("-", "").isalnum():
            raise ValueError(f"name must be a non-empty identifier (letters, digits, _ and -), got {self.name!r}")
        for attr in ("config", "run"):
            if ":" not in getattr(self, attr):
                raise ValueError(f"{attr} must be a dotted path 'package.module:object', got {getattr(self, attr)!r}")

    def config_class(self) -> type:
        """Import and return the config dataclass."""
        cls = load_object(self.config)
        if not dataclasses.is_dataclass(cls):
            raise JobError(f"job kind {self.name!r}: {self.config} is not a dataclass; fix its registration")
        return cls

    def run_function(self) -> Callable[[Any, Any], dict]:
        """Import and return the run function (call only where importing heavy modules is fine)."""
        fn = load_object(self.run)
        if not callable(fn):
            raise JobError(f"job kind {self.name!r}: {self.run} is not callable; fix its registration")
        return fn

    def build_config(self, data: dict[str, Any]) -> Any:
        """Config JSON dict -> validated config instance; bad or unknown fields raise ConfigError."""
        cls = self.config_class()
        if not isinstance(data, dict):
            raise ConfigError(f"config of a {self.name!r} job must be a JSON object, got {type(data).__name__}")
        try:
            if hasattr(cls, "from_dict"):
                return cls.from_dict(data)
            known = {f.name for f in dataclasses.fields(cls) if f.init}
            unknown = sorted(set(data) - known)
            if unknown:
                raise ValueError(f"unknown field(s) {unknown}; known fields are {sorted(known)}")
            return cls(**data)
        except ConfigError:
            raise
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"invalid config for job kind {self.name!r}: {exc}") from None


def config_to_dict(config: Any) -> dict[str, Any]:
    """Config instance -> JSON dict (its own `to_dict` when it has one, else `dataclasses.asdict`)."""
    data = config.to_dict() if hasattr(config, "to_dict") else dataclasses.asdict(config)
    json.dumps(data, allow_nan=False)  # fail loudly here rather than in the store
    return data


def load_object(path: str) -> Any:
    """Import "package.module:attr.sub" and return the object it names."""
    module_name, _, attr = path.partition(":")
    try:
        obj: Any = importlib.import_module(module_name)
    except ImportError as exc:
        raise JobError(f"cannot import {module_name!r} (for {path!r}): {exc}") from exc
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise JobError(f"{module_name!r} has no attribute {attr!r} (for {path!r})") from None
    return obj


# One line per kind.
_BUILTIN_KINDS: tuple[JobKind, ...] = (
    JobKind(
        "sleep",
        "backend.jobs.sleep:SleepConfig",
        "backend.jobs.sleep:run_sleep",
        "diagnostic: sleeps in steps with progress and a checkpoint (checks a worker or a cluster)",
        resumable=True,
    ),
    JobKind(
        "cka",
        "backend.analysis.job_config:CkaJobConfig",
        "backend.analysis.job:run_cka",
        "layer-wise domain CKA of a model between a source and a target dataset (report in <workspace>/analysis)",
        warm=True,
    ),
    JobKind(
        "finetune",
        "backend.training.config:FinetuneConfig",
        "backend.training.job:run_finetune",
        "fine-tune SAM (LoRA / RepSAM / DoRA / AdaLoRA / VeRA / bottleneck adapter / full); run folder in <workspace>/runs",
        resumable=True, warm=True,
    ),
    JobKind(
        "evaluate",
        "backend.evaluation.config:EvaluateJobConfig",
        "backend.evaluation.job:run_evaluate",
        "dataset-level evaluation: every instance through each model, with attributes (failure browser)",
        resumable=True, warm=True,
    ),
    JobKind(
        "experiment_plans",
        "backend.study.cell_config:ExperimentPlansConfig",
        "backend.study.cell_job:run_experiment_plans",
        "one domain's CKA report and rank plans of an experiment suite (<out>/cka/<domain>.json), before its cells",
        warm=True,
    ),
    JobKind(
        "experiment_lr",
        "backend.study.cell_config:ExperimentLrConfig",
        "backend.study.cell_job:run_experiment_lr",
        "one learning-rate trial of an experiment suite's lr stage (validation split; JSON in <out>/lr/)",
        resumable=True, warm=True,
    ),
    JobKind(
        "experiment_cell",
        "backend.study.cell_config:ExperimentCellConfig",
        "backend.study.cell_job:run_experiment_cell",
        "one (variant, domain, seed) cell of an experiment suite; its JSON lands in <out>/cells/",
        resumable=True, warm=True,
    ),
    JobKind(
        "grasp_eval",
        "backend.grasping.config:GraspEvalConfig",
        "backend.grasping.job:run",
        "grasping evaluation in simulation: success / collision / slip per segmentation model",
        resumable=True, warm=True,
    ),
    JobKind(
        "grasp_shard",
        "backend.grasping.shard_config:GraspShardConfig",
        "backend.grasping.sharded:run_shard",
        "one (scenario, model, seed) shard of a grasping evaluation (merged by python -m backend.grasping --executor)",
        resumable=True, warm=True,
    ),
)

_REGISTRY: dict[str, JobKind] = {kind.name: kind for kind in _BUILTIN_KINDS}


def register_kind(kind: JobKind, *, replace: bool = False) -> JobKind:
    """Add a kind to this process's registry (workers only know kinds registered in `_BUILTIN_KINDS`).

    Args:
        kind: the kind to add.
        replace: allow replacing a kind of the same name.

    Returns:
        The kind, so the call can be used as an expression.
    """
    if kind.name in _REGISTRY and not replace and _REGISTRY[kind.name] != kind:
        raise JobError(f"job kind {kind.name!r} is already registered; pass replace=True to override it")
    _REGISTRY[kind.name] = kind
    return kind


def get_kind(name: str) -> JobKind:
    """Look a kind up by name; an unknown name raises ConfigError listing the known ones."""
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise ConfigError(f"unknown job kind {name!r}; known kinds are {kind_names()}") from None


def kind_names() -> list[str]:
    """Names of all registered kinds, sorted."""
    return sorted(_REGISTRY)


def validate_config(kind: str, config: dict[str, Any]) -> dict[str, Any]:
    """Validate a config for a kind and return its canonical JSON dict (defaults filled in).

    Raises:
        ConfigError: unknown kind, unknown field, or a field the config class rejects.
    """
    job_kind = get_kind(kind)
    return config_to_dict(job_kind.build_config(config))

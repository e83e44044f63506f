"""The run-folder format, <workspace>/runs/<run_name>/, as both the training and the model side see it.

    config.json              the resolved FinetuneConfig (backend.training.config)
    adapter/                 what the method trained (PEFT save_pretrained for the PEFT methods)
    depth_head.safetensors   the DepthFusion weights (runs with depth only)
    metrics.json             evaluation, trainable-parameter counts, timing
    train_log.jsonl          one line per logged step: step, loss, lr, time
    checkpoint.pt            latest resumable state (trainable weights, optimizer, step, config)

The training side writes runs (`backend.training.run`); the model side reads back what a run says about the model
it made (`read_run_model`: base, weights, adapter, depth head) and attaches a finished run to a loaded model
(`backend.models.loading.attach_run`). Both name the files through `RunPaths`. Light module (no torch): the
studio's model catalogue lists runs with it at start-up.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from backend.errors import CheckpointError, ConfigError
from backend.models.adapter_config import AdapterConfig
from backend.models.depth_config import DepthConfig

__all__ = ["RunPaths", "RunModel", "read_run_json", "read_run_model", "is_run_folder", "finished_runs"]


@dataclass(frozen=True)
class RunPaths:
    """The files of one run folder."""

    root: Path

    @property
    def config(self) -> Path:
        return self.root / "config.json"

    @property
    def adapter(self) -> Path:
        return self.root / "adapter"

    @property
    def depth_head(self) -> Path:
        return self.root / "depth_head.safetensors"

    @property
    def metrics(self) -> Path:
        return self.root / "metrics.json"

    @property
    def log(self) -> Path:
        return self.root / "train_log.jsonl"

    @property
    def checkpoint(self) -> Path:
        return self.root / "checkpoint.pt"


@dataclass(frozen=True)
class RunModel:
    """What a run folder's config.json says about the model the run made.

    Args:
        model: registry name of the base architecture.
        weights: "embedded", "random" or a safetensors path (the run's base weights).
        base_seed: seed of a random base.
        adapter: the adaptation method.
        depth: the depth fusion (its head is depth_head.safetensors when enabled).
        image_size: the input side the run trained at (None = the architecture's own).
    """

    model: str
    weights: str
    base_seed: int
    adapter: AdapterConfig
    depth: DepthConfig
    image_size: int | None = None

    @property
    def base(self) -> str:
        """The `load_model` name of the base: `random:<model>`, `<model>` (shipped weights) or the weights path."""
        if self.weights == "random":
            return f"random:{self.model}"
        return self.model if self.weights == "embedded" else self.weights


def read_run_json(root: str | Path) -> dict[str, Any]:
    """config.json of a run folder as a dict (`CheckpointError` when `root` is not a run folder)."""
    p = RunPaths(Path(root)).config
    if not p.exists():
        raise CheckpointError(f"{root} is not a run folder (no config.json); runs live in <workspace>/runs/<name>/")
    try:
        d = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{p} is not valid JSON ({e})") from e
    if not isinstance(d, dict):
        raise CheckpointError(f"{p} holds a {type(d).__name__}, not a run config object")
    return d


def read_run_model(root: str | Path) -> RunModel:
    """The model part of a run folder's config (`CheckpointError` when it is missing or invalid)."""
    d = read_run_json(root)
    try:
        return RunModel(model=str(d["model"]), weights=str(d["weights"]), base_seed=int(d["base_seed"]),
                        adapter=AdapterConfig.from_dict(d["adapter"]), depth=DepthConfig.from_dict(d["depth"]),
                        image_size=None if d.get("image_size") is None else int(d["image_size"]))
    except KeyError as e:
        raise CheckpointError(f"{RunPaths(Path(root)).config} lacks the field {e.args[0]!r}: not a run config") from e
    except (ConfigError, TypeError, ValueError) as e:
        raise CheckpointError(f"{RunPaths(Path(root)).config} is not a valid run config: {e}") from e


def is_run_folder(path: str | Path) -> bool:
    """Whether `path` holds a run's config.json and adapter/ (what `load_model` loads as a run)."""
    paths = RunPaths(Path(path))
    return paths.config.exists() and paths.adapter.is_dir()


def finished_runs(workspace: str | Path) -> list[Path]:
    """Run folders of a workspace that finished (config.json and metrics.json written), sorted by name."""
    runs = Path(workspace) / "runs"
    if not runs.exists():
        return []
    return sorted(d for d in runs.iterdir() if RunPaths(d).config.exists() and RunPaths(d).metrics.exists())

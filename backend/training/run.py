"""A run folder in the workspace, <workspace>/runs/<run_name>/, and turning one back into a model.

    config.json              the resolved FinetuneConfig
    adapter/                 what the method trained (PEFT save_pretrained for the PEFT methods)
    depth_head.safetensors   the DepthFusion weights (runs with depth only)
    metrics.json             evaluation, trainable-parameter counts, timing
    train_log.jsonl          one line per logged step: step, loss, lr, time
    checkpoint.pt            latest resumable state (trainable weights, optimizer, step, config)

Every file is written atomically (temp file + rename), except the append-only log.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file
from safetensors.torch import save as st_save

from backend.data.imageio import atomic_write_bytes, write_json
from backend.errors import CheckpointError, ConfigError
from backend.models.adapters import load_adapted, save_adapted
from backend.models.depth_fusion import DepthFusion
from backend.training.config import FinetuneConfig

__all__ = ["RunPaths", "run_paths", "write_config", "read_config", "append_log", "read_log", "save_checkpoint",
           "load_checkpoint", "save_outputs", "load_run", "attach_run", "write_metrics", "read_metrics"]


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


def run_paths(cfg: FinetuneConfig) -> RunPaths:
    """<cfg.workspace>/runs/<cfg.resolved_run_name>."""
    return RunPaths(Path(cfg.workspace) / "runs" / cfg.resolved_run_name)


def write_config(paths: RunPaths, cfg: FinetuneConfig) -> None:
    atomic_write_bytes(paths.config, cfg.to_json().encode())


def read_config(root: str | Path) -> FinetuneConfig:
    """The FinetuneConfig of a run folder (`CheckpointError` when it is not one)."""
    p = RunPaths(Path(root)).config
    if not p.exists():
        raise CheckpointError(f"{root} is not a run folder (no config.json); runs live in <workspace>/runs/<name>/")
    try:
        return FinetuneConfig.from_json(p.read_text())
    except ConfigError as e:
        raise CheckpointError(f"{p} is not a valid run config: {e}") from e


def append_log(paths: RunPaths, record: dict[str, Any]) -> None:
    paths.root.mkdir(parents=True, exist_ok=True)
    with open(paths.log, "a") as f:
        f.write(json.dumps(record) + "\n")


def read_log(paths: RunPaths) -> list[dict[str, Any]]:
    if not paths.log.exists():
        return []
    return [json.loads(line) for line in paths.log.read_text().splitlines() if line.strip()]


def truncate_log(paths: RunPaths, step: int) -> None:
    """Drop log lines after `step` (a resumed run re-logs the steps done after its checkpoint)."""
    recs = [r for r in read_log(paths) if r.get("step", 0) <= step]
    atomic_write_bytes(paths.log, "".join(json.dumps(r) + "\n" for r in recs).encode())


def save_checkpoint(paths: RunPaths, state: dict[str, Any]) -> None:
    """torch.save `state` atomically to checkpoint.pt."""
    buf = io.BytesIO()
    torch.save(state, buf)
    atomic_write_bytes(paths.checkpoint, buf.getvalue())


def load_checkpoint(paths: RunPaths) -> dict[str, Any] | None:
    """The checkpoint of the run, or None when there is none (`CheckpointError` when it is unreadable)."""
    if not paths.checkpoint.exists():
        return None
    try:
        return torch.load(paths.checkpoint, map_location="cpu", weights_only=True)
    except Exception as e:
        raise CheckpointError(f"{paths.checkpoint} is unreadable ({e}); delete it to restart the run") from e


def write_metrics(paths: RunPaths, metrics: dict[str, Any]) -> None:
    write_json(paths.metrics, metrics)


def read_metrics(root: str | Path) -> dict[str, Any] | None:
    p = RunPaths(Path(root)).metrics
    return json.loads(p.read_text()) if p.exists() else None


def save_outputs(paths: RunPaths, model, cfg: FinetuneConfig) -> None:
    """Write adapter/ (and depth_head.safetensors) of a trained AdaptedSAM."""
    save_adapted(model.sam, cfg.adapter, paths.adapter)
    if model.fusion is not None:
        state = {k: v.detach().cpu().contiguous() for k, v in model.fusion.state_dict().items()}
        atomic_write_bytes(paths.depth_head, st_save(state))


def load_run(root: str | Path, *, device: str | torch.device = "cpu"):
    """A run folder -> the trained model (base + adapter + depth head) in eval mode, ready to predict.

    Returns an `AdaptedSAM` with `.config` (the run's FinetuneConfig) set. `CheckpointError` when the folder
    is incomplete (e.g. a run still training: wait for it to finish, or load its checkpoint).
    """
    from backend.training.model import AdaptedSAM, build_base

    paths = RunPaths(Path(root))
    cfg = read_config(root)
    if cfg.adapter.method != "zero-shot" and not paths.adapter.exists():
        raise CheckpointError(f"{paths.adapter} is missing: the run has not finished (see train_log.jsonl)")
    base = build_base(cfg.model, cfg.weights, base_seed=cfg.base_seed)
    C = int(base.config.vision_config.output_channels)
    sam = load_adapted(base, cfg.adapter, paths.adapter)
    fusion = None
    if cfg.depth.enabled:
        if not paths.depth_head.exists():
            raise CheckpointError(f"{paths.depth_head} is missing although the run fuses depth")
        fusion = DepthFusion(C, width=cfg.depth.width, gate_hidden=cfg.depth.gate_hidden, gate_bias=cfg.depth.gate_bias,
                             min_std_m=cfg.depth.min_std_m)
        try:
            fusion.load_state_dict(load_file(str(paths.depth_head)), strict=True)
        except Exception as e:
            raise CheckpointError(f"{paths.depth_head} does not fit the run's depth config ({e})") from e
    model = AdaptedSAM(sam, fusion, method=cfg.adapter.method).to(device).eval()
    model.config = cfg
    return model


def attach_run(handle, root: str | Path, *, name: str | None = None) -> str:
    """Attach a finished run to a predictor's `LoadedModel` (backend.models.loading.load_model): its PEFT adapter
    and, for depth runs, its fusion head, both under `name` (default: the run folder name). Returns the name.

    Use `SamPredictor(handle, adapter=name, embedding_transform=name if depth else None)`. Only the PEFT methods
    can be attached (SAM-Adapter / full fine-tuning change the base: use `load_run` for those). The handle must
    hold the run's base weights (`ModelError` when it visibly does not).
    """
    from backend.errors import ModelError
    from backend.models.adapters import PEFT_METHODS

    paths = RunPaths(Path(root))
    cfg = read_config(root)
    name = name or paths.root.name
    if cfg.adapter.method not in PEFT_METHODS:
        raise ModelError(f"run {paths.root.name} uses {cfg.adapter.method!r}, which is not a PEFT adapter; load it "
                         "with backend.training.run.load_run instead")
    expected = f"random:{cfg.model}:seed{cfg.base_seed}" if cfg.weights == "random" else None
    if getattr(handle.info, "name", cfg.model) != cfg.model or (expected and handle.model_id != expected):
        raise ModelError(f"run {paths.root.name} was trained on {expected or cfg.model} ({cfg.weights} weights) but the "
                         f"model is {handle.model_id}: load that base model first")
    handle.load_adapter(paths.adapter, name=name)
    if cfg.depth.enabled:
        fusion = DepthFusion(int(handle.base.config.vision_config.output_channels), width=cfg.depth.width,
                             gate_hidden=cfg.depth.gate_hidden, gate_bias=cfg.depth.gate_bias,
                             min_std_m=cfg.depth.min_std_m)
        fusion.load_state_dict(load_file(str(paths.depth_head)), strict=True)
        handle.add_fusion(name, fusion)
    return name

"""Writing a fine-tune run folder, <workspace>/runs/<run_name>/, and turning one back into a trainable model.

The folder's files are named by `backend.models.run_folder.RunPaths` (the format both sides share: the model
layer reads runs back for prediction with `read_run_model` / `attach_run`). Every file is written atomically
(temp file + rename), except the append-only log.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import save as st_save

from backend.atomic import atomic_write_bytes
from backend.data.imageio import write_json
from backend.errors import CheckpointError, ConfigError
from backend.models.adapters import load_adapted, save_adapted
from backend.models.methods import get_method
from backend.models.loading import attach_run, load_depth_head
from backend.models.run_folder import RunPaths, read_run_json
from backend.training.config import FinetuneConfig
from backend.training.model import AdaptedSAM, build_base

__all__ = ["RunPaths", "run_paths", "write_config", "read_config", "append_log", "read_log", "truncate_log",
           "save_outputs", "load_run", "attach_run", "write_metrics"]


def run_paths(cfg: FinetuneConfig) -> RunPaths:
    """<cfg.workspace>/runs/<cfg.resolved_run_name>."""
    return RunPaths(Path(cfg.workspace) / "runs" / cfg.resolved_run_name)


def write_config(paths: RunPaths, cfg: FinetuneConfig) -> None:
    atomic_write_bytes(paths.config, cfg.to_json().encode())


def read_config(root: str | Path) -> FinetuneConfig:
    """The FinetuneConfig of a run folder (`CheckpointError` when it is not one)."""
    try:
        return FinetuneConfig.from_dict(read_run_json(root))
    except ConfigError as e:
        raise CheckpointError(f"{RunPaths(Path(root)).config} is not a valid run config: {e}") from e


def append_log(paths: RunPaths, record: dict[str, Any]) -> None:
    paths.root.mkdir(parents=True, exist_ok=True)
    with open(paths.log, "a") as f:
        f.write(json.dumps(record) + "\n")


def curve_path(paths: RunPaths) -> Path:
    """The run's learning curve: one JSON line per `FinetuneConfig.eval_at` step."""
    return paths.root / "curve.jsonl"


def read_curve(paths: RunPaths) -> list[dict[str, Any]]:
    """The learning-curve points written so far ({"step", "eval"}), a torn last line ignored."""
    path = curve_path(paths)
    out = []
    for line in path.read_text().splitlines() if path.exists() else ():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def append_curve(paths: RunPaths, record: dict[str, Any]) -> None:
    """Append one learning-curve point (flushed and fsynced: a kill leaves at most a torn line)."""
    with open(curve_path(paths), "a") as f:
        f.write(json.dumps(record, allow_nan=False) + "\n")
        f.flush()
        os.fsync(f.fileno())


def read_log(paths: RunPaths) -> list[dict[str, Any]]:
    if not paths.log.exists():
        return []
    return [json.loads(line) for line in paths.log.read_text().splitlines() if line.strip()]


def truncate_log(paths: RunPaths, step: int) -> None:
    """Drop log lines after `step` (a resumed run re-logs the steps done after its checkpoint)."""
    recs = [r for r in read_log(paths) if r.get("step", 0) <= step]
    atomic_write_bytes(paths.log, "".join(json.dumps(r) + "\n" for r in recs).encode())


def write_metrics(paths: RunPaths, metrics: dict[str, Any]) -> None:
    write_json(paths.metrics, metrics)


def save_outputs(paths: RunPaths, model: AdaptedSAM, cfg: FinetuneConfig) -> None:
    """Write adapter/ (and depth_head.safetensors) of a trained AdaptedSAM."""
    save_adapted(model.sam, cfg.adapter, paths.adapter)
    if model.fusion is not None:
        state = {k: v.detach().cpu().contiguous() for k, v in model.fusion.state_dict().items()}
        atomic_write_bytes(paths.depth_head, st_save(state))


def load_run(root: str | Path, *, device: str | torch.device = "cpu") -> AdaptedSAM:
    """A run folder -> the trained model (base + adapter + depth head) in eval mode, ready to predict.

    Returns an `AdaptedSAM` with `.config` (the run's FinetuneConfig) set. `CheckpointError` when the folder
    is incomplete (e.g. a run still training: wait for it to finish, or load its checkpoint).
    """
    paths = RunPaths(Path(root))
    cfg = read_config(root)
    if get_method(cfg.adapter.method).trains and not paths.adapter.exists():
        raise CheckpointError(f"{paths.adapter} is missing: the run has not finished (see train_log.jsonl)")
    base = build_base(cfg.model, cfg.weights, base_seed=cfg.base_seed, image_size=cfg.image_size)
    C = int(base.config.vision_config.output_channels)
    sam = load_adapted(base, cfg.adapter, paths.adapter)
    fusion = load_depth_head(root, cfg.depth, C) if cfg.depth.enabled else None
    model = AdaptedSAM(sam, fusion, method=cfg.adapter.method).to(device).eval()
    model.config = cfg
    return model

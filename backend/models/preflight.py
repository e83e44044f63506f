"""Checks a model or adapter folder's declared sizes before anything is allocated for it.

A Hugging Face `config.json` or a PEFT `adapter_config.json` says how large the modules are; transformers and PEFT
allocate that much before they look at the weights. A folder claiming `hidden_size` 10^6 (~12 GB) or LoRA `r`
10^7 (~15 GB) would exhaust memory first and fail afterwards. These checks read only JSON and safetensors headers
(shapes, no tensor data) and raise `CheckpointError` when the declared sizes are absurd or disagree with the
weights on disk.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError, safe_open

from backend.errors import CheckpointError
from backend.models.adapter_config import MAX_RANK

__all__ = ["MAX_PARAMETERS", "tensor_shapes", "check_hf_dir", "check_adapter_dir"]

MAX_PARAMETERS = 2_000_000_000  # 3x Meta's SAM ViT-H (641M): a larger "SAM" is a damaged or hostile config


def tensor_shapes(path: Path) -> dict[str, tuple[int, ...]]:
    """name -> shape of every tensor of a safetensors file, read from its header only."""
    try:
        with safe_open(str(path), framework="pt") as fh:
            return {k: tuple(fh.get_slice(k).get_shape()) for k in fh.keys()}
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"{path} is not a readable safetensors file ({e})") from e


def _read_json(path: Path) -> dict[str, Any]:
    try:
        d = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, ValueError) as e:
        raise CheckpointError(f"{path} is not readable JSON ({e})") from e
    if not isinstance(d, dict):
        raise CheckpointError(f"{path} holds a JSON {type(d).__name__}, not an object")
    return d


def check_hf_dir(path: Path) -> None:
    """A Hugging Face SamModel folder: its config builds a model of at most MAX_PARAMETERS whose every tensor has
    the shape `model.safetensors` stores (built on the meta device: nothing is allocated).

    Raises:
        CheckpointError: unreadable config, too large, or shapes / keys that do not match the weights.
    """
    from transformers import SamConfig, SamModel

    _read_json(path / "config.json")
    try:
        config = SamConfig.from_pretrained(str(path), local_files_only=True)
        with torch.device("meta"):
            model = SamModel(config)
    except (OSError, ValueError, TypeError, RuntimeError, KeyError) as e:
        raise CheckpointError(f"{path}/config.json does not describe a SamModel ({e})") from e
    want = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    n = sum(int(torch.Size(s).numel()) for s in want.values())
    if n > MAX_PARAMETERS:
        raise CheckpointError(f"{path}/config.json describes a model of {n:,} parameters (more than {MAX_PARAMETERS:,}); "
                              "it is damaged or not a SAM config")
    weights = path / "model.safetensors"
    if not weights.exists():
        return
    have = tensor_shapes(weights)
    wrong = [f"{k}: config {want[k]}, weights {have[k]}" for k in want if k in have and have[k] != want[k]]
    missing = [k for k in want if k not in have and "shared_image_embedding" not in k and "shared_embedding" not in k]
    if wrong or missing:
        raise CheckpointError(f"{path}: config.json does not match model.safetensors ({len(wrong)} shapes differ, "
                              f"{len(missing)} tensors missing, e.g. {(wrong + missing)[:2]}); nothing was loaded")


def check_adapter_dir(path: Path) -> None:
    """A PEFT adapter folder: every declared rank is an integer in [0, MAX_RANK], and without a per-module rank
    pattern `r` is not above the largest rank its stored LoRA weights hold.

    Raises:
        CheckpointError: naming the field and what the weights hold.
    """
    cfg = _read_json(path / "adapter_config.json")
    declared = {k: cfg[k] for k in ("r", "init_r", "target_r") if cfg.get(k) is not None}
    pattern = cfg.get("rank_pattern") or {}
    if not isinstance(pattern, dict):
        raise CheckpointError(f"{path}/adapter_config.json: rank_pattern must be an object, got {type(pattern).__name__}")
    declared.update({f"rank_pattern[{k}]": v for k, v in pattern.items() if not isinstance(v, list)})
    bad = {k: v for k, v in declared.items()
           if not (isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= MAX_RANK)}
    if bad:
        raise CheckpointError(f"{path}/adapter_config.json declares rank(s) {dict(list(bad.items())[:3])}: ranks must be "
                              f"integers in [0, {MAX_RANK}]; the file is damaged or not one of this project's adapters")
    weights = path / "adapter_model.safetensors"
    r = declared.get("r")
    if not weights.exists() or pattern or r is None or "init_r" in declared:
        return
    ranks = [s[0] for k, s in tensor_shapes(weights).items() if ".lora_A." in k and len(s) == 2]
    if ranks and r > max(ranks):
        raise CheckpointError(f"{path}/adapter_config.json declares r = {r} but its weights hold rank {max(ranks)} at "
                              "most; the config is damaged (nothing was allocated)")

"""Loading a state dict into a SamModel strictly, with errors that name the file and the mismatch."""

from __future__ import annotations

from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file
from transformers import SamModel

from backend.errors import CheckpointError

__all__ = ["load_state", "load_state_into"]


def load_state(model: SamModel, state: dict[str, torch.Tensor], path: Path) -> None:
    """Load `state` into `model` strictly; `CheckpointError` naming `path` (where it came from) on any mismatch."""
    own = model.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    if missing or unexpected:
        raise CheckpointError(
            f"{path} does not match the SAM layout its shapes imply: {len(missing)} missing tensors "
            f"(e.g. {missing[:3]}), {len(unexpected)} unexpected (e.g. {unexpected[:3]})"
        )
    for k, v in own.items():
        if tuple(state[k].shape) != tuple(v.shape):
            hint = (": the weights were trained at another input size (for the embedded sam-tiny, "
                    "`python scripts/resize_embedded.py` interpolates them to the registry's)") if k.endswith("pos_embed") else ""
            raise CheckpointError(f"{path}: tensor {k} has shape {tuple(state[k].shape)}, expected {tuple(v.shape)}{hint}")
    model.load_state_dict({k: state[k].to(own[k].dtype) for k in own}, strict=True)


def load_state_into(model: SamModel, path: Path) -> SamModel:
    """Load a safetensors state dict into `model` (strict), with errors that name the file."""
    if not path.exists():
        raise CheckpointError(f"weights file {path} does not exist")
    try:
        state = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"{path} is not a readable safetensors file ({e}); re-download or re-export it") from e
    load_state(model, state, path)
    return model

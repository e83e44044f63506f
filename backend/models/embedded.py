"""The embedded `sam-tiny` weights that ship in the repo: where they live, how they are saved and loaded."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from transformers import SamModel

from backend.errors import CheckpointError
from backend.models.registry import build_model

__all__ = ["WEIGHTS_DIR", "weights_path", "card_path", "save_embedded", "load_embedded", "embedded_metrics"]

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


def weights_path(name: str = "sam-tiny") -> Path:
    return WEIGHTS_DIR / f"{name}.safetensors"


def card_path(name: str = "sam-tiny") -> Path:
    """The JSON beside the weights: recipe config, step, measured metrics and learning curve."""
    return WEIGHTS_DIR / f"{name}.json"


def _atomic_write_bytes(path: Path, write) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def save_embedded(model: SamModel, metrics: dict[str, Any], *, name: str = "sam-tiny",
                  dtype: torch.dtype = torch.float16) -> Path:
    """Write the model's weights (as `dtype`) and its card JSON atomically into the weights folder."""
    state = {k: v.detach().to("cpu", dtype if v.is_floating_point() else v.dtype).contiguous()
             for k, v in model.state_dict().items()}
    # shared_image_embedding / prompt_encoder.shared_embedding are tied: safetensors refuses shared storage
    state = {k: v.clone() for k, v in state.items()}
    _atomic_write_bytes(weights_path(name), lambda p: save_file(state, p, metadata={"format": "pt", "model": name}))
    _atomic_write_bytes(card_path(name), lambda p: Path(p).write_text(json.dumps(metrics, indent=1)))
    return weights_path(name)


def embedded_metrics(name: str = "sam-tiny") -> dict[str, Any] | None:
    """The card JSON of the shipped weights, or None when there are none."""
    p = card_path(name)
    return json.loads(p.read_text()) if p.exists() else None


def load_state_into(model: SamModel, path: Path) -> SamModel:
    """Load a safetensors state dict into `model` (strict), with errors that name the file."""
    if not path.exists():
        raise CheckpointError(f"weights file {path} does not exist")
    try:
        state = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"{path} is not a readable safetensors file ({e}); re-download or re-export it") from e
    own = model.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    if missing or unexpected:
        raise CheckpointError(
            f"{path} does not match the architecture: {len(missing)} missing keys (e.g. {missing[:3]}), "
            f"{len(unexpected)} unexpected keys (e.g. {unexpected[:3]})"
        )
    bad = [k for k in own if tuple(own[k].shape) != tuple(state[k].shape)]
    if bad:
        k = bad[0]
        raise CheckpointError(f"{path}: tensor {k} has shape {tuple(state[k].shape)}, expected {tuple(own[k].shape)}")
    model.load_state_dict({k: v.to(own[k].dtype) for k, v in state.items()}, strict=True)
    return model


def load_embedded(name: str = "sam-tiny", *, device: str = "cpu") -> SamModel:
    """Build `name` and load the weights shipped in the repo (`CheckpointError` when they are missing)."""
    path = weights_path(name)
    if not path.exists():
        raise CheckpointError(
            f"the embedded weights {path} are missing; train them with `python -m backend.models.pretrain` "
            "or check out the repository with its weights"
        )
    model = build_model(name, device="cpu")
    load_state_into(model, path)
    model.repsam_pretrained = True  # type: ignore[attr-defined]
    return model.to(device).eval()

"""Resumable checkpoints (weights, optimizer, step, config, ...) as one torch file, written atomically.

Fine-tuning (`<run>/checkpoint.pt`) and pretraining (`<workspace>/pretrain/<model>/checkpoint.pt`) both save and
read their checkpoints here, so a run cut off at any moment leaves either the old file or the new one, never half.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import torch

from backend.atomic import atomic_write_bytes
from backend.errors import CheckpointError

__all__ = ["save_checkpoint", "load_checkpoint"]


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> None:
    """`torch.save` `state` (tensors, numbers, strings, lists and dicts only) atomically to `path`."""
    buf = io.BytesIO()
    torch.save(state, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: str | Path) -> dict[str, Any] | None:
    """The checkpoint at `path` on the CPU (`weights_only=True`), or None when there is none.

    Raises:
        CheckpointError: the file exists but cannot be read (truncated, not a checkpoint).
    """
    path = Path(path)
    if not path.exists():
        return None
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises RuntimeError/UnpicklingError/EOFError/... for bad files
        raise CheckpointError(f"{path} is unreadable ({e}); delete it to restart the run") from e

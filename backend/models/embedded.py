"""The embedded `sam-tiny` weights that ship in the repo: where they live, how they are saved and loaded."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import save
from transformers import SamModel

from backend.atomic import atomic_write_bytes, atomic_write_json
from backend.errors import CheckpointError
from backend.models.registry import build_model
from backend.models.state_dict import load_state_into

__all__ = ["WEIGHTS_DIR", "weights_path", "card_path", "save_embedded", "load_embedded", "embedded_metrics", "quality_line",
           "input_changes"]

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


def weights_path(name: str = "sam-tiny", *, root: Path | None = None) -> Path:
    """The shipped safetensors of `name` (in `root`, default the repo's weights folder)."""
    return (root or WEIGHTS_DIR) / f"{name}.safetensors"


def card_path(name: str = "sam-tiny", *, root: Path | None = None) -> Path:
    """The JSON beside the weights: recipe config, step, measured metrics and learning curve."""
    return (root or WEIGHTS_DIR) / f"{name}.json"


def save_embedded(model: SamModel, metrics: dict[str, Any], *, name: str = "sam-tiny",
                  dtype: torch.dtype = torch.float16, root: Path | None = None) -> Path:
    """Write the model's weights (as `dtype`) and its card JSON atomically into the weights folder."""
    state = {k: v.detach().to("cpu", dtype if v.is_floating_point() else v.dtype).contiguous()
             for k, v in model.state_dict().items()}
    # shared_image_embedding / prompt_encoder.shared_embedding are tied: safetensors refuses shared storage
    state = {k: v.clone() for k, v in state.items()}
    atomic_write_bytes(weights_path(name, root=root), save(state, metadata={"format": "pt", "model": name}))
    atomic_write_json(card_path(name, root=root), metrics)
    return weights_path(name, root=root)


def embedded_metrics(name: str = "sam-tiny", *, root: Path | None = None) -> dict[str, Any] | None:
    """The card JSON of the shipped weights, or None when there are none."""
    p = card_path(name, root=root)
    return json.loads(p.read_text()) if p.exists() else None


def input_changes(card: dict[str, Any]) -> list[dict[str, Any]]:
    """The card's recorded changes of input size, oldest first: [{step, from_px, to_px}]."""
    return list(card.get("input_resized") or [])


def quality_line(card: dict[str, Any] | None) -> str:
    """One line on what the shipped weights measured (for model pickers), '' when the card has no metrics."""
    m = (card or {}).get("metrics") or {}
    step = (card or {}).get("step")
    head = f"pretraining step {step}: " if step is not None else ""
    if "camera_point_miou" in m:
        return (f"{head}held-out natural 640x480 point mIoU {m['camera_point_miou']:.2f}, box "
                f"{m['camera_box_miou']:.2f}")
    if "point_miou" in m:
        return f"{head}held-out natural point mIoU {m['point_miou']:.2f}, box {m.get('box_miou', float('nan')):.2f}"
    return ""


def load_embedded(name: str = "sam-tiny", *, device: str = "cpu") -> SamModel:
    """Build `name` and load the weights shipped in the repo (`CheckpointError` when they are missing)."""
    path = weights_path(name)
    if not path.exists():
        raise CheckpointError(
            f"the embedded weights {path} are missing; train them with `python -m backend.training.pretrain` "
            "or check out the repository with its weights"
        )
    model = build_model(name, device="cpu")
    load_state_into(model, path)
    model.repsam_pretrained = True  # type: ignore[attr-defined]
    return model.to(device).eval()

"""`full`: full fine-tuning, every weight trains (the prompt encoder's fixed Fourier matrix excepted, a buffer in
Meta's SAM). Saved as one model.safetensors; it has no adapter budget and cannot be attached to a predictor."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from backend.models.methods import Method, register
from backend.models.methods.common import load_tensors, save_tensors

if TYPE_CHECKING:
    from torch import nn

    from backend.models.adapter_config import AdapterConfig

MODEL_FILE = "model.safetensors"


class Full(Method):
    name = "full"
    label = "full fine-tuning"
    order = 20
    all_weights = True

    def attach(self, model: nn.Module, cfg: AdapterConfig, *, total_steps: int) -> nn.Module:
        for p in model.parameters():
            p.requires_grad_(True)
        # the prompt Fourier matrix is a fixed buffer in Meta's SAM: full fine-tuning leaves it alone too
        model.shared_image_embedding.positional_embedding.requires_grad_(False)
        return model

    def save(self, model: nn.Module, cfg: AdapterConfig, directory: Path) -> Path:
        directory.mkdir(parents=True, exist_ok=True)
        save_tensors(model.state_dict(), directory / MODEL_FILE)
        return directory

    def load(self, base: nn.Module, cfg: AdapterConfig, directory: Path) -> nn.Module:
        from backend.errors import ModelError

        missing, unexpected = base.load_state_dict(load_tensors(directory / MODEL_FILE), strict=False)
        if unexpected or [k for k in missing if "shared_embedding" not in k]:
            raise ModelError(f"{directory / MODEL_FILE} does not match the base model "
                             f"(missing {missing[:3]}, unexpected {unexpected[:3]})")
        return base


register(Full())

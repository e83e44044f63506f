"""`bottleneck-adapter` (read from the legacy name `sam-adapter`): a residual, zero-initialised bottleneck MLP of
width `adapter_width` after each encoder block's attention (Houlsby-style; its modules: backend.models.sam_adapter).
It is not Chen et al.'s SAM-Adapter (that is `sam-adapter-chen`, sam_adapter_chen.py)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

from backend.models.methods import Method, Shapes, register
from backend.models.methods.common import load_tensors, save_tensors, train_decoder

if TYPE_CHECKING:
    from torch import nn

    from backend.models.adapter_config import AdapterConfig


class BottleneckAdapter(Method):
    name = "bottleneck-adapter"
    vit_only = True
    label = "bottleneck adapter"
    order = 80
    size_field = "adapter_width"
    budget_matched = True
    in_studio = False

    def attach(self, model: nn.Module, cfg: AdapterConfig, *, total_steps: int) -> nn.Module:
        from backend.models.sam_adapter import insert_sam_adapters

        for p in insert_sam_adapters(model, cfg.adapter_width).parameters():
            p.requires_grad_(True)
        train_decoder(model, cfg)
        return model

    def encoder_params(self, cfg: AdapterConfig, shapes: Shapes) -> int:
        from backend.models.sam_adapter import sam_adapter_params

        return sam_adapter_params(shapes[0][-1][1], cfg.adapter_width, len(shapes))

    def save(self, model: nn.Module, cfg: AdapterConfig, directory: Path) -> Path:
        """sam_adapter.safetensors + mask_decoder.safetensors + sam_adapter.json ({"width": ...})."""
        from backend.data.imageio import atomic_write_bytes
        from backend.models.sam_adapter import sam_adapter_state

        directory.mkdir(parents=True, exist_ok=True)
        save_tensors(sam_adapter_state(model), directory / "sam_adapter.safetensors")
        save_tensors(model.mask_decoder.state_dict(), directory / "mask_decoder.safetensors")
        atomic_write_bytes(directory / "sam_adapter.json", json.dumps({"width": cfg.adapter_width}).encode())
        return directory

    def load(self, base: nn.Module, cfg: AdapterConfig, directory: Path) -> nn.Module:
        from backend.models.sam_adapter import insert_sam_adapters, load_sam_adapter_state

        meta = json.loads((directory / "sam_adapter.json").read_text())
        insert_sam_adapters(base, int(meta["width"]))
        load_sam_adapter_state(base, load_tensors(directory / "sam_adapter.safetensors"))
        base.mask_decoder.load_state_dict(load_tensors(directory / "mask_decoder.safetensors"))
        return base


register(BottleneckAdapter())

"""`sam-adapter-chen`: Chen et al.'s SAM-Adapter (2023, "SAM Fails to Segment Anything?", arXiv 2304.09148) on a
frozen encoder: per block, a lightweight MLP over the sum of a patch-embedding feature and a patch embedding of
the image's FFT high-frequency component, through one up-projection shared by all blocks, added to the block's
input (modules: layers/sam_adapter_chen.py). Width d = dim // `AdapterConfig.sam_adapter_scale` (theirs: 32).

The name is not `sam-adapter`: that older name is read as `bottleneck-adapter`, which saved runs used it for, so a
saved run never changes method. Its adapter/ folder: sam_adapter_chen.safetensors (the prompt generator),
mask_decoder.safetensors and sam_adapter_chen.json ({"scale": ...}). Not a PEFT method: no predictor attachment,
no export (like the bottleneck adapter).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

from backend.config_json import require
from backend.models.methods import Method, Shapes, register
from backend.models.methods.common import load_tensors, save_tensors, train_decoder

if TYPE_CHECKING:
    from torch import nn

    from backend.models.adapter_config import AdapterConfig

WEIGHTS, META = "sam_adapter_chen.safetensors", "sam_adapter_chen.json"


class SAMAdapterChen(Method):
    name = "sam-adapter-chen"
    vit_only = True
    label = "SAM-Adapter (Chen 2023)"
    order = 90

    def check(self, cfg: AdapterConfig) -> None:
        s = cfg.sam_adapter_scale
        require(isinstance(s, int) and not isinstance(s, bool) and 1 <= s <= 4096, "AdapterConfig",
                "sam_adapter_scale", f"must be an integer in [1, 4096] (the width is dim // scale), got {s!r}")

    def attach(self, model: nn.Module, cfg: AdapterConfig, *, total_steps: int) -> nn.Module:
        from backend.models.methods.layers.sam_adapter_chen import insert_sam_adapter_prompts

        for p in insert_sam_adapter_prompts(model, cfg.sam_adapter_scale).parameters():
            p.requires_grad_(True)
        train_decoder(model, cfg)
        return model

    def params(self, cfg: AdapterConfig, *, dim: int, blocks: int, patch: int) -> int:
        """Exact trainable encoder parameters on an encoder of width `dim`, `blocks` blocks, `patch` px patches."""
        from backend.models.methods.layers.sam_adapter_chen import sam_adapter_chen_params

        return sam_adapter_chen_params(dim, blocks, patch, cfg.sam_adapter_scale)

    def encoder_params(self, cfg: AdapterConfig, shapes: Shapes) -> int:
        from backend.errors import ConfigError

        raise ConfigError("sam-adapter-chen's count needs the patch size, which attention shapes do not give: use "
                          "get_method('sam-adapter-chen').params(cfg, dim=..., blocks=..., patch=...)")

    def save(self, model: nn.Module, cfg: AdapterConfig, directory: Path) -> Path:
        from backend.data.imageio import atomic_write_bytes

        directory.mkdir(parents=True, exist_ok=True)
        save_tensors(model.sam_adapter_prompts.state_dict(), directory / WEIGHTS)
        save_tensors(model.mask_decoder.state_dict(), directory / "mask_decoder.safetensors")
        atomic_write_bytes(directory / META, json.dumps({"scale": cfg.sam_adapter_scale}).encode())
        return directory

    def load(self, base: nn.Module, cfg: AdapterConfig, directory: Path) -> nn.Module:
        from backend.errors import CheckpointError
        from backend.models.methods.layers.sam_adapter_chen import insert_sam_adapter_prompts, load_prompts_state

        if not (directory / META).exists():
            raise CheckpointError(f"{directory / META} is missing: not a sam-adapter-chen adapter folder")
        insert_sam_adapter_prompts(base, int(json.loads((directory / META).read_text())["scale"]))
        load_prompts_state(base, load_tensors(directory / WEIGHTS))
        base.mask_decoder.load_state_dict(load_tensors(directory / "mask_decoder.safetensors"))
        return base


register(SAMAdapterChen())

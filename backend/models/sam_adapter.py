"""The bottleneck adapter (method `bottleneck-adapter`, formerly `sam-adapter`): a bottleneck MLP after each
encoder block's attention, residual, zero-init (Houlsby-style).

It is NOT Chen et al.'s (2023) SAM-Adapter, which adds prompts made from task-specific information (the image's
high-frequency component and the patch embedding, through a per-block tuning MLP and a shared up-projection) to
the input of every block (that is the method `sam-adapter-chen`, backend/models/methods/sam_adapter_chen.py); the
old name survives only as an alias so saved runs still load.

PEFT has no such method, so it is a small module here. The adapters live in `model.sam_adapter` (a ModuleList,
one per block) and act through forward hooks on `vision_encoder.layers[i].attn.proj`, so the base weights keep
their names and a plain SAM state dict still loads into the adapted model.
"""

from __future__ import annotations

import torch
from torch import nn

from backend.errors import CheckpointError, ModelError

__all__ = ["BottleneckAdapter", "insert_sam_adapters", "sam_adapter_params", "sam_adapter_state",
           "load_sam_adapter_state"]


class BottleneckAdapter(nn.Module):
    """x -> x + up(GELU(down(x))); `up` starts at zero so the adapted model equals the base at step 0.

    Input/output float[..., dim] (tokens last).
    """

    def __init__(self, dim: int, width: int) -> None:
        super().__init__()
        self.down = nn.Linear(dim, width)
        self.act = nn.GELU()
        self.up = nn.Linear(width, dim)
        nn.init.zeros_(self.up.weight)
        nn.init.zeros_(self.up.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.up(self.act(self.down(x)))


def sam_adapter_params(dim: int, width: int, blocks: int) -> int:
    """Exact trainable parameters of the bottleneck adapter on `blocks` blocks of width `dim`: blocks * (2*dim*width + width + dim)."""
    return blocks * (2 * dim * width + width + dim)


def insert_sam_adapters(model: nn.Module, width: int) -> nn.ModuleList:
    """Add one bottleneck adapter per encoder block of a SamModel (in place) and return them.

    Args:
        model: a transformers SamModel (module names as in backend.models.registry).
        width: bottleneck width.
    """
    if hasattr(model, "sam_adapter"):
        raise ModelError("this model already has bottleneck-adapter modules; build a fresh base model first")
    layers = model.vision_encoder.layers
    dim = layers[0].attn.proj.out_features
    ref = layers[0].attn.proj.weight
    adapters = nn.ModuleList([BottleneckAdapter(dim, width) for _ in layers]).to(device=ref.device, dtype=ref.dtype)
    model.sam_adapter = adapters
    for layer, adapter in zip(layers, adapters):
        layer.attn.proj.register_forward_hook(lambda _m, _inp, out, a=adapter: a(out))
    return adapters


def sam_adapter_state(model: nn.Module) -> dict[str, torch.Tensor]:
    """The adapter weights only (keys relative to `model.sam_adapter`)."""
    if not hasattr(model, "sam_adapter"):
        raise ModelError("this model has no bottleneck-adapter modules (insert_sam_adapters first)")
    return {k: v.detach().cpu().contiguous() for k, v in model.sam_adapter.state_dict().items()}


def load_sam_adapter_state(model: nn.Module, state: dict[str, torch.Tensor]) -> None:
    """Load weights saved by `sam_adapter_state` (strict; `CheckpointError` naming the mismatch)."""
    try:
        model.sam_adapter.load_state_dict(state, strict=True)
    except (RuntimeError, AttributeError) as e:
        raise CheckpointError(f"the bottleneck-adapter weights do not fit this model ({e}); check the run's model and "
                              "adapter_width") from e

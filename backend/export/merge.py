"""A plain SamModel with one PEFT adapter merged into its weights (W' = W + ΔW), the loaded model left untouched.

PEFT does the merging (`merge_and_unload`: LoRA and RepSAM's per-block ranks, DoRA's magnitude, AdaLoRA, VeRA) on a
copy, and its `modules_to_save` copy of the mask decoder becomes the decoder. The merged model runs the encoder
without the adapter's extra matmuls, which is what export and the studio's merged fast path use.
"""

from __future__ import annotations

import copy

from torch import nn

from backend.errors import ExportError
from backend.models.handle import LoadedModel

__all__ = ["merged_sam", "leftover_adapter_modules"]


def leftover_adapter_modules(model: nn.Module) -> list[str]:
    """Names of modules that are still PEFT layers or wrappers (empty when everything was merged)."""
    from peft.tuners.tuners_utils import BaseTunerLayer

    names = []
    for name, m in model.named_modules():
        if isinstance(m, BaseTunerLayer) or type(m).__name__ in ("ModulesToSaveWrapper", "AuxiliaryTrainingWrapper"):
            names.append(name)
    return names


def merged_sam(handle: LoadedModel, adapter: str | None) -> nn.Module:
    """The SamModel of `handle` under `adapter` (None = the zero-shot base), with the adapter merged.

    Returns `handle.base` itself when the handle holds no adapter (do not modify it), else a merged copy in eval
    mode (memory: one more copy of the model's weights). Raises `ExportError` naming the adapter and the module
    when PEFT cannot merge it.
    """
    with handle.lock:
        if handle.peft is None:
            if adapter is not None:
                raise ExportError(f"{handle.info.label} holds no adapter named {adapter!r}")
            return handle.base
        if adapter is not None and adapter not in handle.adapters:
            raise ExportError(f"no adapter named {adapter!r} on {handle.info.label}; loaded: {handle.adapters}")
        peft_copy = copy.deepcopy(handle.peft)
    try:
        if adapter is None:
            sam = peft_copy.unload()
        else:
            peft_copy.set_adapter(adapter)
            sam = peft_copy.merge_and_unload(safe_merge=True, adapter_names=[adapter])
    except (ValueError, RuntimeError, NotImplementedError, AttributeError) as e:
        raise ExportError(f"the image encoder's adapter {adapter!r} cannot be merged into its weights by PEFT "
                          f"({type(e).__name__}: {e}); only an adapter PEFT can merge can be exported") from e
    left = leftover_adapter_modules(sam)
    if left:
        raise ExportError(f"after merging adapter {adapter!r}, {len(left)} module(s) are still adapter layers "
                          f"(first: {left[0]}): PEFT could not fold them into plain weights, so they cannot be "
                          "exported")
    return sam.eval()

"""A plain SamModel with one PEFT adapter merged into its weights (W' = W + ΔW), the loaded model left untouched.

PEFT does the merging (`merge_and_unload`: LoRA and RepSAM's per-block ranks, DoRA's magnitude, AdaLoRA, VeRA) on a
copy, and its `modules_to_save` copy of the mask decoder becomes the decoder. The merged model runs the encoder
without the adapter's extra matmuls, which is what export and the studio's merged fast path use:
`MergedEncoder(handle, adapter)` is an image encoder a `SamPredictor` embeds with instead of PEFT's unmerged
forward (its embeddings equal PEFT's to float rounding, so it shares their cache key).
"""

from __future__ import annotations

import copy
import threading

import torch
from torch import nn

from backend.errors import ExportError
from backend.models.handle import LoadedModel

__all__ = ["merged_sam", "leftover_adapter_modules", "MergedEncoder"]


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


class MergedEncoder:
    """The image encoder of `handle` under `adapter` with the adapter merged: one extra copy of the encoder's
    weights (`nbytes`), built once. Call it with pixels float[1, 3, S, S] (normalised, padded) -> embeddings
    float[1, C, g, g], like `SamModel.get_image_embeddings`.

    Args:
        handle: the loaded model (not modified).
        adapter: the PEFT adapter to merge (a name in `handle.adapters`).
    """

    def __init__(self, handle: LoadedModel, adapter: str) -> None:
        if adapter is None:
            raise ExportError("MergedEncoder needs an adapter to merge (the zero-shot base is already plain)")
        self.adapter = adapter
        self.encoder = merged_sam(handle, adapter).vision_encoder.eval()
        self.cache_id = ""  # equal to the unmerged embeddings up to float rounding: the same cache entries
        self.lock = threading.Lock()

    @property
    def nbytes(self) -> int:
        """Memory of the merged copy's weights, bytes."""
        return sum(p.numel() * p.element_size() for p in self.encoder.parameters()) + \
            sum(b.numel() * b.element_size() for b in self.encoder.buffers())

    def __call__(self, pixels: torch.Tensor) -> torch.Tensor:
        with self.lock, torch.no_grad():
            return self.encoder(pixels)[0]

"""HQ-SAM's official checkpoint layout (SysCV/sam-hq `sam_hq_vit_*.pth`) -> transformers `SamHQModel` keys.

Pure functions over state dicts (no IO): `convert_hq_state_dict` renames the keys (SAM's parts as in
meta_convert, plus the HQ decoder's own modules), `hq_architecture` reads the sizes off the shapes and matches
them against the registry (`sam-hq-vit-b/l/h`). The model itself is `backend.models.hq_model.HQSamModel`.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping

import torch

from backend.errors import CheckpointError
from backend.models.meta_convert import Architecture, convert_meta_state_dict, infer_architecture, is_meta_layout
from backend.models.hq_model import hq_config
from backend.models.registry import MODELS

__all__ = ["HQ_KEY_MAP", "is_hq_layout", "convert_hq_state_dict", "hq_architecture", "HQ_NAMES"]

HQ_NAMES = {"sam-vit-b": "sam-hq-vit-b", "sam-vit-l": "sam-hq-vit-l", "sam-vit-h": "sam-hq-vit-h"}
"""Registry name of the HQ-SAM of each SAM size (the ViT, prompt encoder and SAM decoder are SAM's)."""

# The HQ decoder's own modules (official name -> SamHQModel name); the SAM parts convert as in meta_convert.
HQ_KEY_MAP: tuple[tuple[str, str], ...] = (
    ("mask_decoder.hf_token.", "mask_decoder.hq_token."),
    ("mask_decoder.compress_vit_feat.0.", "mask_decoder.compress_vit_conv1."),
    ("mask_decoder.compress_vit_feat.1.", "mask_decoder.compress_vit_norm."),
    ("mask_decoder.compress_vit_feat.3.", "mask_decoder.compress_vit_conv2."),
    ("mask_decoder.embedding_encoder.0.", "mask_decoder.encoder_conv1."),
    ("mask_decoder.embedding_encoder.1.", "mask_decoder.encoder_norm."),
    ("mask_decoder.embedding_encoder.3.", "mask_decoder.encoder_conv2."),
    ("mask_decoder.embedding_maskfeature.0.", "mask_decoder.mask_conv1."),
    ("mask_decoder.embedding_maskfeature.1.", "mask_decoder.mask_norm."),
    ("mask_decoder.embedding_maskfeature.3.", "mask_decoder.mask_conv2."),
)
_HF_MLP = re.compile(r"mask_decoder\.hf_mlp\.layers\.(\d+)\.(.*)")


def is_hq_layout(state: Mapping[str, torch.Tensor]) -> bool:
    """True for an HQ-SAM state dict, official (`mask_decoder.hf_token`) or transformers (`mask_decoder.hq_token`)."""
    return "mask_decoder.hf_token.weight" in state or "mask_decoder.hq_token.weight" in state


def convert_hq_state_dict(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Rename an official HQ-SAM state dict (`sam_hq_vit_*.pth`) to `SamHQModel` keys (tensors are not copied).

    Raises:
        CheckpointError: not the official HQ-SAM layout.
    """
    if not (is_meta_layout(state) and "mask_decoder.hf_token.weight" in state):
        raise CheckpointError("not an official HQ-SAM state dict: expected `image_encoder.*` and "
                              "`mask_decoder.hf_token.weight` (SysCV/sam-hq sam_hq_vit_*.pth)")
    n_mlp = 1 + max(int(m.group(1)) for k in state if (m := _HF_MLP.match(k)))
    hq, sam = {}, {}
    for k, v in state.items():
        if m := _HF_MLP.match(k):
            i = int(m.group(1))
            name = "proj_in" if i == 0 else "proj_out" if i == n_mlp - 1 else f"layers.{i - 1}"
            hq[f"mask_decoder.hq_mask_mlp.{name}.{m.group(2)}"] = v
            continue
        for old, new in HQ_KEY_MAP:
            if k.startswith(old):
                hq[new + k[len(old):]] = v
                break
        else:
            sam[k] = v
    return {**convert_meta_state_dict(sam), **hq}


def hq_architecture(state: Mapping[str, torch.Tensor]) -> Architecture:
    """The architecture of a `SamHQModel`-layout state dict, read from its tensor shapes: its `config` is a
    SamHQConfig, its registry name `sam-hq-vit-b/l/h` or None (then its spec is named `custom`).

    Raises:
        CheckpointError: a tensor HQ-SAM needs is missing, or the HQ fusion does not fit the ViT.
    """
    arch = infer_architecture(state)
    key = "mask_decoder.compress_vit_conv1.weight"
    if key not in state:
        raise CheckpointError(f"the checkpoint has no tensor {key!r}; it is not a complete HQ-SAM checkpoint")
    vit_dim = int(state[key].shape[0])  # ConvTranspose2d weights are [in, out, k, k]
    if vit_dim != arch.spec.hidden:
        raise CheckpointError(f"the HQ decoder fuses {vit_dim}-channel ViT features but the ViT is "
                              f"{arch.spec.hidden} wide: not a consistent HQ-SAM checkpoint")
    name = HQ_NAMES.get(arch.registry_name or "")
    spec = MODELS[name] if name else dataclasses.replace(arch.spec, family="sam-hq",
                                                         description=f"custom HQ-SAM: {arch.spec.description}")
    return Architecture(hq_config(arch.config, vit_dim), False, name, spec)  # type: ignore[arg-type]

"""HQ-SAM (Ke et al., NeurIPS 2023) through transformers' `SamHQModel`: the official checkpoint layout, and a model
whose image embedding is one tensor, so the predictor, its cache and the studio treat it like any SAM.

HQ-SAM keeps SAM's ViT and prompt encoder and adds to the mask decoder an HQ output token, its MLP, and a fusion of
the image embedding with the ViT's early features (the output of its first global-attention block). Those early
features are part of what `set_image` must keep: `HQSamModel.get_image_embeddings` returns them stacked under the
image embedding along channels (float[B, C + vit_dim, g, g]), and `forward(image_embeddings=...)` splits them off
again. `forward` given only the C-channel embedding (training, depth fusion) decodes without the early features.

Pure functions over state dicts (no IO) for the key conversion: `convert_hq_state_dict` renames the official
`sam_hq_vit_*.pth` keys (SysCV/sam-hq) to `SamHQModel`'s, `hq_architecture` reads the sizes off the shapes.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping
from typing import Any

import torch
from transformers import SamConfig, SamHQConfig, SamHQModel

from backend.errors import CheckpointError
from backend.models.meta_convert import Architecture, convert_meta_state_dict, infer_architecture, is_meta_layout
from backend.models.registry import MODELS

__all__ = ["HQSamModel", "HQ_KEY_MAP", "is_hq_layout", "convert_hq_state_dict", "hq_config", "hq_architecture",
           "HQ_NAMES"]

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


def hq_config(c: SamConfig, vit_dim: int) -> SamHQConfig:
    """The `SamHQConfig` of a SAM config whose HQ decoder fuses ViT features of `vit_dim` channels."""
    return SamHQConfig(vision_config=c.vision_config.to_dict(), prompt_encoder_config=c.prompt_encoder_config.to_dict(),
                       mask_decoder_config={**c.mask_decoder_config.to_dict(), "vit_dim": int(vit_dim)},
                       initializer_range=c.initializer_range)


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


def _fix_decoder_upscaling(decoder: torch.nn.Module) -> None:
    """Make transformers' `SamHQMaskDecoder` upscale the two-way transformer's image output, as HQ-SAM (and SAM) do.

    transformers 5.27's `SamHQMaskDecoder.forward` unpacks the transformer's (tokens, image) outputs as
    `point_embedding, iou_token_out` and then upscales its *input* image embedding (with a transpose of H and W)
    instead: its masks differ from the official code's (max |logit| error 0.5 on a random tiny model; see
    tests/backend/models/test_hq_sam.py). Two hooks put the right tensor in: the transformer's image output
    float[B, 1, h*w, C] is kept and becomes the input of `upscale_conv1` (float[B, C, h, w]). Where a later
    transformers passes the right tensor already, the hooks give it the same tensor.
    """
    kept: dict[str, torch.Tensor] = {}

    def keep(_module: torch.nn.Module, _args: Any, output: Any) -> None:
        kept["image"] = output[1]

    def use(_module: torch.nn.Module, args: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, ...] | None:
        image = kept.pop("image", None)
        if image is None:  # upscale_conv1 called on its own: leave it alone
            return None
        x = args[0]
        return (image.transpose(-1, -2).reshape(x.shape).to(x.dtype), *args[1:])

    decoder.transformer.register_forward_hook(keep)
    decoder.upscale_conv1.register_forward_pre_hook(use)


class HQSamModel(SamHQModel):
    """`SamHQModel` whose image embedding carries the ViT's early features (see the module docstring).

    `hq_token_only` (HQ-SAM's option: the HQ mask alone instead of SAM's mask + the HQ correction) defaults to
    False, as in the official predictor.
    """

    def __init__(self, config: SamHQConfig) -> None:
        super().__init__(config)
        _fix_decoder_upscaling(self.mask_decoder)

    @property
    def embedding_channels(self) -> int:
        """Channels of `get_image_embeddings`' output: the image embedding's, then the early ViT features'."""
        return int(self.config.vision_config.output_channels) + int(self.config.mask_decoder_config.vit_dim)

    @torch.no_grad()
    def get_image_embeddings(self, pixel_values: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        """float[B, 3, S, S] normalised pixels -> float[B, C + vit_dim, g, g]: the image embedding stacked on the
        output of the ViT's first global-attention block."""
        out = self.vision_encoder(pixel_values=pixel_values)
        early = out.intermediate_embeddings[0].permute(0, 3, 1, 2)
        return torch.cat([out.last_hidden_state, early.to(out.last_hidden_state.dtype)], dim=1)

    def forward(self, *args: Any, image_embeddings: torch.Tensor | None = None, **kwargs: Any) -> Any:
        """`SamHQModel.forward`; a stacked embedding from `get_image_embeddings` is split into the image embedding
        and `intermediate_embeddings`."""
        c = int(self.config.vision_config.output_channels)
        if image_embeddings is not None and image_embeddings.shape[1] == self.embedding_channels:
            kwargs["intermediate_embeddings"] = [image_embeddings[:, c:].permute(0, 2, 3, 1)]
            image_embeddings = image_embeddings[:, :c]
        return super().forward(*args, image_embeddings=image_embeddings, **kwargs)

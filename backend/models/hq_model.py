"""HQ-SAM (Ke et al., NeurIPS 2023) as a transformers `SamHQModel` whose image embedding is one tensor, so the
predictor, its cache and the studio treat it like any SAM.

HQ-SAM keeps SAM's ViT and prompt encoder and adds to the mask decoder an HQ output token, its MLP, and a fusion of
the image embedding with the ViT's early features (the output of its first global-attention block). Those early
features are part of what `set_image` must keep: `HQSamModel.get_image_embeddings` returns them stacked under the
image embedding along channels (float[B, C + vit_dim, g, g]), and `forward(image_embeddings=...)` splits them off
again. `forward` given only the C-channel embedding (training, depth fusion) decodes without the early features.
Checkpoints: `backend.models.hq_sam` (official layout) and `backend.models.loading`.
"""

from __future__ import annotations

from typing import Any

import torch
from transformers import SamConfig, SamHQConfig, SamHQModel

__all__ = ["HQSamModel", "hq_config"]


def hq_config(c: SamConfig, vit_dim: int) -> SamHQConfig:
    """The `SamHQConfig` of a SAM config whose HQ decoder fuses ViT features of `vit_dim` channels."""
    return SamHQConfig(vision_config=c.vision_config.to_dict(), prompt_encoder_config=c.prompt_encoder_config.to_dict(),
                       mask_decoder_config={**c.mask_decoder_config.to_dict(), "vit_dim": int(vit_dim)},
                       initializer_range=c.initializer_range)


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

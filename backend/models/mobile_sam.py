"""MobileSAM (Zhang et al., 2023) as a transformers `SamModel` whose `vision_encoder` is a TinyViT.

MobileSAM distils SAM ViT-H's image encoder into a 5M-parameter TinyViT (`backend.models.tinyvit`) and keeps SAM's
prompt encoder and mask decoder unchanged. Its image embedding is SAM's (d_model channels on the 64 x 64 grid at
1024 px) and its input is SAM's (longest side resized to 1024, SAM's normalisation, zero padding), so the
predictor, its cache, depth fusion and the studio treat it as any SAM: only the encoder differs. Checkpoints
(`mobile_sam.pt`): `backend.models.mobile_sam_convert`.
"""

from __future__ import annotations

from typing import Any

import torch
from transformers import SamConfig, SamMaskDecoderConfig, SamModel, SamPromptEncoderConfig, SamVisionConfig

from backend.models.tinyvit import TinyVitEncoder, TinyVitShape

__all__ = ["MobileSamModel", "mobile_sam_config"]


def mobile_sam_config(shape: TinyVitShape, *, decoder_mlp: int = 2048, init_std: float = 0.02) -> SamConfig:
    """The `SamConfig` of a MobileSAM: its vision part describes only what the prompt encoder and the project read
    (input size, stride, embedding channels; `hidden_size` = the trunk's last width); the ViT it would build is
    not built (`num_hidden_layers=0`) and `MobileSamModel` puts the TinyViT in its place."""
    d = shape.d_model
    vision = SamVisionConfig(hidden_size=shape.dims[3], output_channels=d, num_hidden_layers=0,
                             num_attention_heads=shape.heads[-1], image_size=shape.image_size, patch_size=shape.patch,
                             num_pos_feats=d // 2, use_abs_pos=False, global_attn_indexes=[],
                             initializer_range=init_std)
    prompt = SamPromptEncoderConfig(hidden_size=d, image_size=shape.image_size, patch_size=shape.patch)
    decoder = SamMaskDecoderConfig(hidden_size=d, mlp_dim=decoder_mlp, iou_head_hidden_dim=d)
    cfg = SamConfig(vision_config=vision.to_dict(), prompt_encoder_config=prompt.to_dict(),
                    mask_decoder_config=decoder.to_dict(), initializer_range=init_std)
    cfg.tinyvit = shape.to_dict()  # type: ignore[attr-defined]
    return cfg


class MobileSamModel(SamModel):
    """`SamModel` with MobileSAM's TinyViT as `vision_encoder` (`forward`, `get_image_embeddings` and the decoder
    are SamModel's). `tinyvit_shape` says the encoder's sizes."""

    def __init__(self, config: SamConfig, shape: TinyVitShape | None = None) -> None:
        super().__init__(config)
        if shape is None:
            raw: Any = getattr(config, "tinyvit", None)
            if raw is None:
                raise ValueError("MobileSamModel needs its TinyViT sizes: pass shape= or a config from mobile_sam_config")
            shape = TinyVitShape(**{k: tuple(v) if isinstance(v, list) else v for k, v in dict(raw).items()})
        self.tinyvit_shape = shape
        self.vision_encoder = TinyVitEncoder(shape)

    @torch.no_grad()
    def get_image_embeddings(self, pixel_values: torch.Tensor, **kwargs: Any) -> torch.Tensor:  # type: ignore[override]
        """float[B, 3, S, S] normalised, padded pixels -> the image embedding float[B, d_model, g, g]."""
        return self.vision_encoder(pixel_values).last_hidden_state

"""The two graphs of an exported SAM, as torch modules that `torch.onnx.export` traces.

- `EncoderGraph`: pixels float32[1, 3, S, S] (normalised, padded: `preprocess.json`) [+ depth float32[1, 1, S, S]
  metres, 0 = missing, for a depth-fusion run] -> image_embeddings float32[1, C, g, g] (after depth fusion).
- `DecoderGraph`: SAM's prompt encoder + mask decoder in Meta's ONNX convention: point_coords float32[1, N, 2]
  (model-input pixels, x y), point_labels float32[1, N] (1 positive, 0 negative, 2 / 3 a box's top-left /
  bottom-right corner, -1 padding: one padding point when there is no box), mask_input float32[1, 1, s, s] with
  has_mask_input float32[1] (1 = use it) -> low_res_logits float32[1, K, s, s], iou_scores float32[1, K].
  N is dynamic; K = 3 (multimask) or 1, one graph each (transformers' decoder picks its masks by a Python flag).

The decoder computes exactly what `SamModel(image_embeddings=..., input_points=..., input_boxes=...)` does (the
same modules, the same sums), with boxes as labelled corner points, as transformers' `_embed_boxes` encodes them.
"""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = ["EncoderGraph", "DecoderGraph"]


class EncoderGraph(nn.Module):
    """SAM's image encoder (adapter already merged into its weights) [+ the run's depth-fusion head]."""

    def __init__(self, sam: nn.Module, fusion: nn.Module | None = None) -> None:
        super().__init__()
        self.vision_encoder = sam.vision_encoder
        self.fusion = fusion

    def forward(self, pixels: torch.Tensor, depth: torch.Tensor | None = None) -> torch.Tensor:
        emb = self.vision_encoder(pixels)[0]
        if self.fusion is not None:
            emb = self.fusion.fuse(emb, depth)
        return emb


class DecoderGraph(nn.Module):
    """Prompt encoder + mask decoder of a SamModel for one image and one prompt of N labelled points."""

    def __init__(self, sam: nn.Module, *, multimask: bool) -> None:
        super().__init__()
        self.prompt_encoder = sam.prompt_encoder
        self.mask_decoder = sam.mask_decoder
        self.multimask = bool(multimask)
        self.input_size = float(sam.config.prompt_encoder_config.image_size)
        with torch.no_grad():
            self.register_buffer("image_pe", sam.get_image_wide_positional_embeddings().detach().clone())

    def _fourier(self, coords: torch.Tensor) -> torch.Tensor:
        """SamPositionalEmbedding of pixel coordinates (already shifted to pixel centres) [..., 2] -> [..., C]."""
        pe = self.prompt_encoder.shared_embedding
        c = coords / self.input_size
        c = (2 * c - 1) @ pe.positional_embedding
        c = 2 * math.pi * c
        return torch.cat([torch.sin(c), torch.cos(c)], dim=-1)

    def forward(self, image_embeddings: torch.Tensor, point_coords: torch.Tensor, point_labels: torch.Tensor,
                mask_input: torch.Tensor, has_mask_input: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        pe = self.prompt_encoder
        emb = self._fourier(point_coords + 0.5)  # [1, N, C]
        lab = point_labels[..., None]
        emb = torch.where(lab == -1, pe.not_a_point_embed.weight, emb)
        for k in range(4):
            emb = torch.where(lab == k, emb + pe.point_embed[k].weight, emb)
        sparse = emb[:, None]  # [1, 1, N, C]: one mask per prompt
        g = int(self.image_pe.shape[-1])
        no_mask = pe.no_mask_embed.weight.reshape(1, -1, 1, 1).expand(1, -1, g, g)
        has = has_mask_input.reshape(1, 1, 1, 1)
        dense = has * pe.mask_embed(mask_input) + (1 - has) * no_mask
        masks, iou = self.mask_decoder(image_embeddings=image_embeddings, image_positional_embeddings=self.image_pe,
                                       sparse_prompt_embeddings=sparse, dense_prompt_embeddings=dense,
                                       multimask_output=self.multimask)
        return masks[:, 0], iou[:, 0]

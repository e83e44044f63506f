"""SAM 2 (Ravi et al., 2024; Hiera encoder) as a transformers `Sam2Model` whose image embedding is one tensor, so the
predictor, its cache and the studio treat it like any SAM.

SAM 2's mask decoder reads three feature maps of the image: the image embedding (`d` channels on a g x g grid) and
two higher-resolution maps (d/4 channels at 2g, d/8 at 4g) that sharpen the mask upscaling. `set_image` must keep all
three: `Sam2ImageModel.get_image_embeddings` returns them packed into one float[B, 4d, g, g] (the embedding, then the
2g map and the 4g map space-to-depth (`pixel_unshuffle`) onto the g grid: lossless), and
`forward(image_embeddings=...)` unpacks them. The image goes in resized to a square (no padding, as SAM 2 does):
`LoadedModel.square_input`. Architectures: `Sam2Shape` (registry.py names the released ones); Meta's checkpoints:
`backend.models.sam2_convert`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch
import torch.nn.functional as F
from transformers import Sam2Config, Sam2Model

__all__ = ["Sam2Shape", "sam2_config", "Sam2ImageModel", "SAM2_PATCH"]

SAM2_PATCH = 16
"""Pixels per image-embedding token (Hiera's stride-4 patch embedding, then 2 of its 3 query-pooling stages)."""


@dataclass(frozen=True)
class Sam2Shape:
    """The sizes of a SAM 2 model (Meta's `sam2.1_hiera_*.yaml`, the parts that change between sizes).

    Args:
        embed_dim: Hiera's width at stage 1 (doubles at every stage).
        heads: attention heads at stage 1 (doubles at every stage).
        stages: blocks per stage (4 stages).
        global_attn: indices of the blocks with global attention (the others attend within windows).
        window: attention window side per stage, tokens.
        bkg: side of the background positional embedding, interpolated to the stage-1 grid.
        d_model: the FPN neck's and the mask decoder's width (256 in every released model).
        image_size: square input side, pixels (1024 in every released model).
    """

    embed_dim: int
    heads: int
    stages: tuple[int, ...]
    global_attn: tuple[int, ...]
    window: tuple[int, ...] = (8, 4, 14, 7)
    bkg: tuple[int, int] = (7, 7)
    d_model: int = 256
    image_size: int = 1024

    def __post_init__(self) -> None:
        if len(self.stages) != 4 or min(self.stages) < 1:
            raise ValueError(f"Sam2Shape.stages must be 4 positive block counts, got {self.stages}")
        if len(self.window) != 4:
            raise ValueError(f"Sam2Shape.window must have one window side per stage (4), got {self.window}")
        if any(not 0 <= b < sum(self.stages) for b in self.global_attn):
            raise ValueError(f"Sam2Shape.global_attn {self.global_attn} must index the {sum(self.stages)} blocks")
        if self.image_size % (SAM2_PATCH * 2) or self.d_model % 8:
            raise ValueError(f"Sam2Shape: image_size ({self.image_size}) must be a multiple of 32 and d_model "
                             f"({self.d_model}) of 8")

    @property
    def dims(self) -> tuple[int, ...]:
        """Width of each stage's blocks."""
        return tuple(self.embed_dim * 2 ** i for i in range(4))

    @property
    def stage_of_block(self) -> tuple[int, ...]:
        """The stage (0-3) of every block."""
        return tuple(s for s, n in enumerate(self.stages) for _ in range(n))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def sam2_config(shape: Sam2Shape) -> Sam2Config:
    """The transformers `Sam2Config` of `shape`, with the mask decoder configured as Meta's image predictor's (no
    dynamic multimask selection: a single-mask request returns the first mask token's mask)."""
    s = shape.image_size
    hiera = dict(
        model_type="sam2_hiera_det_model", hidden_size=shape.embed_dim, num_attention_heads=shape.heads,
        image_size=[s, s], blocks_per_stage=list(shape.stages), embed_dim_per_stage=list(shape.dims),
        num_attention_heads_per_stage=[shape.heads * 2 ** i for i in range(4)],
        window_size_per_stage=list(shape.window), global_attention_blocks=list(shape.global_attn),
        window_positional_embedding_background_size=list(shape.bkg),
    )
    g = s // SAM2_PATCH
    vision = dict(backbone_config=hiera, backbone_channel_list=list(reversed(shape.dims)),
                  backbone_feature_sizes=[[4 * g, 4 * g], [2 * g, 2 * g], [g, g]], fpn_hidden_size=shape.d_model)
    return Sam2Config(vision_config=vision,
                      prompt_encoder_config=dict(hidden_size=shape.d_model, image_size=s, patch_size=SAM2_PATCH),
                      mask_decoder_config=dict(hidden_size=shape.d_model, iou_head_hidden_dim=256,
                                               dynamic_multimask_via_stability=False))


class Sam2ImageModel(Sam2Model):
    """`Sam2Model` whose image embedding packs its three feature maps into one tensor (see the module docstring).

    Exposes what `backend.models.handle.LoadedModel` reads off a model: `input_size` (square input side, pixels),
    `embedding_grid`, `embedding_channels`, `output_channels` (the plain image embedding's) and `square_input`.
    """

    square_input = True

    @property
    def input_size(self) -> int:
        return int(self.config.prompt_encoder_config.image_size)

    @property
    def embedding_grid(self) -> int:
        return self.input_size // int(self.config.prompt_encoder_config.patch_size)

    @property
    def output_channels(self) -> int:
        return int(self.config.mask_decoder_config.hidden_size)

    @property
    def embedding_channels(self) -> int:
        """Channels of the packed embedding: d (image embedding) + d (2g map, 2x2 onto g) + 2d (4g map, 4x4)."""
        return 4 * self.output_channels

    def pack(self, maps: list[torch.Tensor]) -> torch.Tensor:
        """[float[B, d/8, 4g, 4g], float[B, d/4, 2g, 2g], float[B, d, g, g]] -> float[B, 4d, g, g]."""
        s0, s1, emb = maps
        return torch.cat([emb, F.pixel_unshuffle(s1, 2), F.pixel_unshuffle(s0, 4)], dim=1)

    def unpack(self, packed: torch.Tensor) -> list[torch.Tensor]:
        """The inverse of `pack`: float[B, 4d, g, g] -> the decoder's three maps, highest resolution first."""
        d = self.output_channels
        return [F.pixel_shuffle(packed[:, 2 * d:], 4), F.pixel_shuffle(packed[:, d:2 * d], 2), packed[:, :d]]

    def embed(self, pixel_values: torch.Tensor) -> torch.Tensor:
        """`get_image_embeddings` with gradients (training): float[B, 3, S, S] -> float[B, 4d, g, g], packed."""
        b = pixel_values.shape[0]
        maps = list(self.get_image_features(pixel_values, return_dict=True).fpn_hidden_states)
        maps[-1] = maps[-1] + self.no_memory_embedding
        return self.pack([m.permute(1, 2, 0).reshape(b, -1, *size) for m, size in zip(maps, self.backbone_feature_sizes)])

    @torch.no_grad()
    def get_image_embeddings(self, pixel_values: torch.Tensor, **kwargs: Any) -> torch.Tensor:  # type: ignore[override]
        """float[B, 3, S, S] normalised pixels (a square resize of the image) -> float[B, 4d, g, g], packed."""
        return self.pack(super().get_image_embeddings(pixel_values, **kwargs))

    def forward(self, *args: Any, image_embeddings: Any = None, **kwargs: Any) -> Any:
        """`Sam2Model.forward`; a packed embedding from `get_image_embeddings` is unpacked first. Output masks are
        float[B, P, K, 4g, 4g] logits, as SamModel's."""
        if isinstance(image_embeddings, torch.Tensor):
            if image_embeddings.shape[1] != self.embedding_channels:
                raise ValueError(f"Sam2ImageModel takes the packed embedding of get_image_embeddings "
                                 f"({self.embedding_channels} channels), got {tuple(image_embeddings.shape)}")
            image_embeddings = self.unpack(image_embeddings)
        return super().forward(*args, image_embeddings=image_embeddings, **kwargs)

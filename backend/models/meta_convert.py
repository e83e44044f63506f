"""Meta's SAM checkpoint layout -> transformers `SamModel` keys, and architecture inference from tensor shapes.

Pure functions over state dicts (no IO): `convert_meta_state_dict` renames keys, `infer_architecture` reads the
sizes (width, depth, heads, global-attention blocks, input size, ...) off the shapes of a transformers-layout
state dict and matches them against the registry (`sam-vit-b/l/h`, `sam-tiny`) or calls them custom.
Works on the meta device (shapes only), so a ViT-H checkpoint layout can be checked without allocating it.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass

import torch
from transformers import SamConfig, SamMaskDecoderConfig, SamPromptEncoderConfig, SamVisionConfig

from backend.errors import CheckpointError
from backend.models.registry import INIT_STD, MODELS, ModelSpec

__all__ = ["META_KEY_MAP", "is_meta_layout", "convert_meta_state_dict", "Architecture", "infer_architecture"]

# Substring replacements applied in order (Meta name -> transformers name); the same table transformers' own
# conversion script uses. The layer indices of the decoder's MLPs (hypernetworks, IoU head) are renumbered
# separately (`_rename`): Meta's layers.0..n-1 become proj_in, layers.0..n-3, proj_out.
META_KEY_MAP: tuple[tuple[str, str], ...] = (
    ("mask_decoder.output_upscaling.0", "mask_decoder.upscale_conv1"),
    ("mask_decoder.output_upscaling.1", "mask_decoder.upscale_layer_norm"),
    ("mask_decoder.output_upscaling.3", "mask_decoder.upscale_conv2"),
    ("mask_downscaling.0", "mask_embed.conv1"),
    ("mask_downscaling.1", "mask_embed.layer_norm1"),
    ("mask_downscaling.3", "mask_embed.conv2"),
    ("mask_downscaling.4", "mask_embed.layer_norm2"),
    ("mask_downscaling.6", "mask_embed.conv3"),
    ("point_embeddings", "point_embed"),
    ("pe_layer.positional_encoding_gaussian_matrix", "shared_embedding.positional_embedding"),
    ("image_encoder", "vision_encoder"),
    ("neck.0", "neck.conv1"),
    ("neck.1", "neck.layer_norm1"),
    ("neck.2", "neck.conv2"),
    ("neck.3", "neck.layer_norm2"),
    ("patch_embed.proj", "patch_embed.projection"),
    (".norm", ".layer_norm"),
    ("blocks", "layers"),
)
_MLP = re.compile(r"(.*\.(?:output_hypernetworks_mlps\.\d+|iou_prediction_head)\.)layers\.(\d+)(\..*)")
_DROPPED = ("pixel_mean", "pixel_std")
_PE = "prompt_encoder.shared_embedding.positional_embedding"


def is_meta_layout(state: Mapping[str, torch.Tensor]) -> bool:
    """True when the keys are Meta's (`image_encoder.blocks.N...`) rather than transformers' (`vision_encoder...`)."""
    return any(k.startswith("image_encoder.") for k in state)


def _rename(key: str, mlp_layers: Mapping[str, int]) -> str:
    m = _MLP.match(key)
    if m:
        i, n = int(m.group(2)), mlp_layers[m.group(1)]
        name = "proj_in" if i == 0 else "proj_out" if i == n - 1 else f"layers.{i - 1}"
        key = f"{m.group(1)}{name}{m.group(3)}"
    for old, new in META_KEY_MAP:
        if old in key:
            key = key.replace(old, new)
    return key


def convert_meta_state_dict(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Rename a Meta SAM state dict (`sam_vit_*.pth` layout) to transformers `SamModel` keys.

    Tensors are not copied. `pixel_mean`/`pixel_std` buffers are dropped (preprocess.py normalises) and the prompt
    encoder's Gaussian matrix is also stored as `shared_image_embedding.positional_embedding` (tied in SamModel).

    Raises:
        CheckpointError: the keys are not Meta's SAM layout.
    """
    if not is_meta_layout(state):
        raise CheckpointError("not a Meta SAM state dict: no `image_encoder.*` keys")
    mlp_layers: dict[str, int] = {}
    for k in state:
        if m := _MLP.match(k):
            mlp_layers[m.group(1)] = max(mlp_layers.get(m.group(1), 0), int(m.group(2)) + 1)
    out = {_rename(k, mlp_layers): v for k, v in state.items() if k not in _DROPPED}
    if _PE in out:
        out["shared_image_embedding.positional_embedding"] = out[_PE]
    return out


@dataclass(frozen=True)
class Architecture:
    """What a checkpoint's shapes say about the model that wrote it.

    Args:
        config: the transformers SamConfig that has exactly these shapes.
        conv_stem: the patch embedding is the project's 3-conv stem (sam-tiny) instead of one patch conv.
        registry_name: the matching registered size (`sam-vit-b`, ...) or None when custom.
        spec: a ModelSpec describing it (the registered one, or one named `custom`).
    """

    config: SamConfig
    conv_stem: bool
    registry_name: str | None
    spec: ModelSpec

    @property
    def size_label(self) -> str:
        s = self.spec
        return self.registry_name or f"custom (ViT {s.blocks} blocks, width {s.hidden}, {s.image_size} px)"


def _need(state: Mapping[str, torch.Tensor], key: str) -> torch.Tensor:
    if key not in state:
        raise CheckpointError(f"the checkpoint has no tensor {key!r}; it is not a complete SAM checkpoint")
    return state[key]


def _count(state: Mapping[str, torch.Tensor], pattern: str) -> int:
    rx = re.compile(pattern)
    return len({int(m.group(1)) for k in state if (m := rx.match(k))})


def infer_architecture(state: Mapping[str, torch.Tensor]) -> Architecture:
    """Infer the SAM architecture of a transformers-layout state dict from its tensor shapes (no values read).

    Not recoverable from shapes and taken as SAM's: the mask decoder's 8 attention heads, GELU/ReLU activations.

    Raises:
        CheckpointError: a tensor SAM needs is missing, or the shapes are inconsistent.
    """
    pre = "vision_encoder."
    conv_stem = f"{pre}patch_embed.projection.0.weight" in state
    if conv_stem:
        convs = sorted(int(m.group(1)) for k in state if (m := re.match(rf"{pre}patch_embed\.projection\.(\d+)\.weight", k)))
        hidden = int(state[f"{pre}patch_embed.projection.{convs[-1]}.weight"].shape[0])
        patch = 2 ** len(convs)
    else:
        w = _need(state, f"{pre}patch_embed.projection.weight")
        hidden, patch = int(w.shape[0]), int(w.shape[2])
    pos = _need(state, f"{pre}pos_embed")
    grid = int(pos.shape[1])
    image_size = grid * patch
    blocks = _count(state, rf"{pre}layers\.(\d+)\.")
    if blocks == 0:
        raise CheckpointError("the checkpoint has no image-encoder blocks (`vision_encoder.layers.N`)")
    rel = [state.get(f"{pre}layers.{i}.attn.rel_pos_h") for i in range(blocks)]
    use_rel_pos = all(r is not None for r in rel)
    if use_rel_pos:
        head_dim = int(rel[0].shape[1])
        spans = [int(r.shape[0]) for r in rel]
        global_attn = tuple(i for i, s in enumerate(spans) if s == 2 * grid - 1)
        local = [s for s in spans if s != 2 * grid - 1]
        window = (local[0] + 1) // 2 if local else grid
        if any(s != local[0] for s in local):
            raise CheckpointError(f"inconsistent relative-position tables across blocks: spans {sorted(set(spans))}")
    else:
        raise CheckpointError("the checkpoint's image encoder has no relative-position tables (attn.rel_pos_h); "
                              "only SAM's relative-position ViT is supported")
    if hidden % head_dim:
        raise CheckpointError(f"encoder width {hidden} is not a multiple of the attention head size {head_dim}")
    heads = hidden // head_dim
    mlp_dim = int(_need(state, f"{pre}layers.0.mlp.lin1.weight").shape[0])
    out_channels = int(_need(state, f"{pre}neck.conv1.weight").shape[0])
    num_pos_feats = int(_need(state, "shared_image_embedding.positional_embedding").shape[1]) \
        if "shared_image_embedding.positional_embedding" in state else int(_need(state, _PE).shape[1])
    mask_in = int(_need(state, "prompt_encoder.mask_embed.conv2.weight").shape[0])
    dec = "mask_decoder."
    dec_layers = _count(state, rf"{dec}transformer\.layers\.(\d+)\.")
    dec_mlp = int(_need(state, f"{dec}transformer.layers.0.mlp.lin1.weight").shape[0])
    ds_rate = out_channels // int(_need(state, f"{dec}transformer.layers.0.cross_attn_token_to_image.q_proj.weight").shape[0])
    n_masks = int(_need(state, f"{dec}mask_tokens.weight").shape[0])
    iou_hidden = int(_need(state, f"{dec}iou_prediction_head.proj_in.weight").shape[0])
    iou_depth = _count(state, rf"{dec}iou_prediction_head\.layers\.(\d+)\.") + 2
    qkv_bias = f"{pre}layers.0.attn.qkv.bias" in state

    vision = SamVisionConfig(
        hidden_size=hidden, output_channels=out_channels, num_hidden_layers=blocks, num_attention_heads=heads,
        image_size=image_size, patch_size=patch, window_size=window, global_attn_indexes=list(global_attn),
        num_pos_feats=num_pos_feats, mlp_dim=mlp_dim, qkv_bias=qkv_bias, use_rel_pos=use_rel_pos,
        initializer_range=INIT_STD,
    )
    prompt = SamPromptEncoderConfig(hidden_size=out_channels, image_size=image_size, patch_size=patch,
                                    mask_input_channels=mask_in)
    decoder = SamMaskDecoderConfig(
        hidden_size=out_channels, mlp_dim=dec_mlp, num_hidden_layers=dec_layers, attention_downsample_rate=ds_rate,
        num_multimask_outputs=n_masks - 1, iou_head_depth=iou_depth, iou_head_hidden_dim=iou_hidden,
    )
    config = SamConfig(vision_config=vision.to_dict(), prompt_encoder_config=prompt.to_dict(),
                       mask_decoder_config=decoder.to_dict(), initializer_range=INIT_STD)
    found = dict(hidden=hidden, blocks=blocks, heads=heads, global_attn=global_attn, image_size=image_size,
                 patch=patch, out_channels=out_channels, window=window, conv_stem=conv_stem, decoder_mlp=dec_mlp)
    standard = (mlp_dim == 4 * hidden and dec_layers == 2 and n_masks == 4 and iou_depth == 3 and ds_rate == 2
                and iou_hidden == out_channels and mask_in == 16 and num_pos_feats == out_channels // 2)
    for name, spec in MODELS.items():
        if spec.family == "sam" and standard and all(getattr(spec, k) == v for k, v in found.items()):
            return Architecture(config, conv_stem, name, spec)
    spec = ModelSpec("custom", **found, description=f"custom SAM: {blocks} blocks, width {hidden}, {image_size} px")
    return Architecture(config, conv_stem, None, spec)

"""Meta's SAM 2 / 2.1 checkpoint layout (facebookresearch/sam2 `sam2*_hiera_*.pt`) -> transformers `Sam2Model` keys,
and the architecture of a SAM 2 state dict read off its tensor shapes.

Pure functions over state dicts (no IO). `convert_sam2_state_dict` renames the image path's tensors (Hiera, FPN
neck, prompt encoder, mask decoder) and sets the video memory's (memory attention and encoder, object pointers)
aside: `Sam2ImageModel` has no use for them. `sam2_architecture` reads the sizes from the shapes and matches them
against the registry (`sam2-hiera-*`, `sam2-toy`): a Hiera's attention heads and global-attention blocks cannot be
read from shapes, so an unregistered size is refused (load its Hugging Face directory, whose config.json says them).
"""

from __future__ import annotations

import re
from collections.abc import Mapping

import torch

from backend.errors import CheckpointError
from backend.models.meta_convert import Architecture
from backend.models.registry import MODELS
from backend.models.sam2_model import sam2_config

__all__ = ["SAM2_KEY_MAP", "MEMORY_PREFIXES", "is_sam2_meta_layout", "is_sam2_layout", "convert_sam2_state_dict",
           "sam2_architecture"]

# Prefix and substring replacements, in order (Meta name -> transformers name). MLP layers are renumbered apart.
SAM2_KEY_MAP: tuple[tuple[str, str], ...] = (
    ("image_encoder.trunk.", "vision_encoder.backbone."),
    ("image_encoder.neck.", "vision_encoder.neck."),
    ("sam_prompt_encoder.", "prompt_encoder."),
    ("sam_mask_decoder.", "mask_decoder."),
    ("patch_embed.proj.", "patch_embed.projection."),
    ("pe_layer.positional_encoding_gaussian_matrix", "shared_embedding.positional_embedding"),
    ("mask_downscaling.0.", "mask_embed.conv1."),
    ("mask_downscaling.1.", "mask_embed.layer_norm1."),
    ("mask_downscaling.3.", "mask_embed.conv2."),
    ("mask_downscaling.4.", "mask_embed.layer_norm2."),
    ("mask_downscaling.6.", "mask_embed.conv3."),
    ("output_upscaling.0.", "upscale_conv1."),
    ("output_upscaling.1.", "upscale_layer_norm."),
    ("output_upscaling.3.", "upscale_conv2."),
    (".out_proj.", ".o_proj."),
    ("norm_final_attn.", "layer_norm_final_attn."),
)
_NORM = re.compile(r"\.norm(\d)\.")
_NECK = re.compile(r"(vision_encoder\.neck\.convs\.\d+)\.conv\.")
_MLP = re.compile(r"(.*\.(?:mlp|output_hypernetworks_mlps\.\d+|iou_prediction_head|pred_obj_score_head))\.layers\.(\d+)\.(.*)")
_POINT = re.compile(r"sam_prompt_encoder\.point_embeddings\.(\d+)\.weight")
MEMORY_PREFIXES = ("memory_attention.", "memory_encoder.", "maskmem_tpos_enc", "no_mem_pos_enc", "no_obj_ptr",
                   "obj_ptr_proj.", "obj_ptr_tpos_proj.", "mask_downsample.", "no_obj_embed_spatial")
"""Meta's video-memory tensors: the image path does not use them."""
_PE = "prompt_encoder.shared_embedding.positional_embedding"


def is_sam2_meta_layout(state: Mapping[str, torch.Tensor]) -> bool:
    """True for Meta's SAM 2 layout (`image_encoder.trunk.*`, `sam_mask_decoder.*`)."""
    return any(k.startswith("image_encoder.trunk.") for k in state) and any(k.startswith("sam_mask_decoder.") for k in state)


def is_sam2_layout(state: Mapping[str, torch.Tensor]) -> bool:
    """True for a SAM 2 state dict in Meta's or transformers' layout (`vision_encoder.backbone.*`)."""
    return is_sam2_meta_layout(state) or any(k.startswith("vision_encoder.backbone.") for k in state)


def _rename(key: str, mlp_layers: Mapping[str, int]) -> str:
    key = _rename_prefix(key)
    if m := _MLP.match(key):
        i, n = int(m.group(2)), mlp_layers[m.group(1)]
        name = "proj_in" if i == 0 else "proj_out" if i == n - 1 else f"layers.{i - 1}"
        key = f"{m.group(1)}.{name}.{m.group(3)}"
    return key


def convert_sam2_state_dict(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Rename Meta's SAM 2 state dict (the `model` entry of `sam2*_hiera_*.pt`) to `Sam2Model` keys.

    Tensors are not copied except the prompt encoder's four point embeddings (float[1, d] each), stacked into
    `prompt_encoder.point_embed.weight` float[4, d]. The video memory's tensors (`MEMORY_PREFIXES`) are dropped;
    `no_mem_embed` becomes `no_memory_embedding`; the prompt encoder's Gaussian matrix is also stored as
    `shared_image_embedding.positional_embedding` (tied in Sam2Model).

    Raises:
        CheckpointError: not Meta's SAM 2 layout.
    """
    if not is_sam2_meta_layout(state):
        raise CheckpointError("not a Meta SAM 2 state dict: expected `image_encoder.trunk.*` and `sam_mask_decoder.*` "
                              "keys (facebookresearch/sam2 sam2.1_hiera_*.pt)")
    kept = [k for k in state if not (k.startswith(MEMORY_PREFIXES) or _POINT.match(k))]
    mlp_layers: dict[str, int] = {}
    for k in kept:
        if m := _MLP.match(_rename_prefix(k)):
            mlp_layers[m.group(1)] = max(mlp_layers.get(m.group(1), 0), int(m.group(2)) + 1)
    out = {("no_memory_embedding" if k == "no_mem_embed" else _rename(k, mlp_layers)): state[k] for k in kept}
    points = sorted((int(m.group(1)), v) for k, v in state.items() if (m := _POINT.match(k)))
    if points:
        out["prompt_encoder.point_embed.weight"] = torch.cat([v for _, v in points], dim=0)
    if _PE in out:
        out["shared_image_embedding.positional_embedding"] = out[_PE]
    return out


def _rename_prefix(key: str) -> str:
    """A key with the prefix/substring map applied but its MLP layers not yet renumbered."""
    for old, new in SAM2_KEY_MAP:
        if old in key:
            key = key.replace(old, new, 1)
    return _NECK.sub(r"\1.", _NORM.sub(r".layer_norm\1.", key))


def _need(state: Mapping[str, torch.Tensor], key: str) -> torch.Tensor:
    if key not in state:
        raise CheckpointError(f"the checkpoint has no tensor {key!r}; it is not a complete SAM 2 checkpoint")
    return state[key]


def sam2_architecture(state: Mapping[str, torch.Tensor]) -> Architecture:
    """The registered SAM 2 architecture whose shapes a `Sam2Model`-layout state dict has.

    Reads: the stage-1 width (patch embedding), the blocks per stage (where the width changes), the window of
    stage 1 (`pos_embed_window`), the background positional embedding's side, d_model (the neck) and the input
    size (implied by nothing in the weights: taken from the matching registered size).

    Raises:
        CheckpointError: a needed tensor is missing, or the shapes match no registered SAM 2 size.
    """
    pre = "vision_encoder.backbone."
    embed = int(_need(state, f"{pre}patch_embed.projection.weight").shape[0])
    n_blocks = len({int(m.group(1)) for k in state if (m := re.match(rf"{re.escape(pre)}blocks\.(\d+)\.", k))})
    if n_blocks == 0:
        raise CheckpointError("the checkpoint has no Hiera blocks (`vision_encoder.backbone.blocks.N`)")
    widths = [int(_need(state, f"{pre}blocks.{i}.attn.proj.weight").shape[0]) for i in range(n_blocks)]
    stages = tuple(sum(1 for w in widths if w == embed * 2 ** s) for s in range(4))
    window0 = int(_need(state, f"{pre}pos_embed_window").shape[-1])
    bkg = tuple(int(x) for x in _need(state, f"{pre}pos_embed").shape[-2:])
    d_model = int(_need(state, "vision_encoder.neck.convs.0.weight").shape[0])
    found = dict(embed_dim=embed, stages=stages, bkg=bkg, d_model=d_model)
    for name, spec in MODELS.items():
        s = spec.sam2
        if s is not None and s.window[0] == window0 and all(getattr(s, k) == v for k, v in found.items()):
            return Architecture(sam2_config(s), False, name, spec)  # type: ignore[arg-type]
    known = ", ".join(n for n, s in MODELS.items() if s.family == "sam2")
    raise CheckpointError(f"a SAM 2 checkpoint of an unregistered size (Hiera width {embed}, blocks per stage {stages}, "
                          f"d_model {d_model}): its attention heads and global-attention blocks are not in the weights. "
                          f"Known sizes: {known}; for another size load its Hugging Face directory (config.json)")

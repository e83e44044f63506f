"""SAM 2's video memory: transformers' `Sam2VideoModel` built from the same checkpoints as the image path.

    video = memory_model(handle)     # handle: a loaded SAM 2 (`load_model`): Meta .pt, HF directory or random:sam2-*

`Sam2MemoryModel` is `Sam2VideoModel` plus two things the propagator needs: the predicted IoU of the mask each
tracked frame kept (`iou_score` in the session's per-frame outputs; the stop rule reads it) and a memory width other
than 64 (transformers fixes the memory attention's key/value width at 64, the released models' memory width; the
test-sized `sam2-toy` uses 16). Its weights come from the same source as the image model's: Meta's `sam2*_hiera_*.pt`
(the image tensors renamed by `sam2_convert`, the memory tensors by `convert_sam2_memory_state_dict`), a Hugging Face
`Sam2VideoModel` directory, or, for a random model, the image model's weights with randomly initialised memory.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from transformers import Sam2VideoConfig, Sam2VideoModel
from transformers.models.sam2_video.modeling_sam2_video import Sam2VideoRoPEAttention

from backend.errors import CheckpointError, ModelError
from backend.models.handle import LoadedModel
from backend.models.sam2_convert import MEMORY_PREFIXES, convert_sam2_state_dict, is_sam2_meta_layout
from backend.models.sam2_model import SAM2_PATCH, Sam2Shape, sam2_config
from backend.models.state_dict import load_state

__all__ = ["MemorySizes", "RELEASED_MEMORY", "MEMORY_SIZES", "sam2_video_config", "Sam2MemoryModel", "convert_sam2_memory_state_dict",
           "memory_model"]


MemorySizes = dict[str, int]
"""Sizes of SAM 2's memory modules (Meta's yaml `memory_attention` / `memory_encoder`), as Sam2VideoConfig keys."""

RELEASED_MEMORY: MemorySizes = {"memory_attention_num_layers": 4, "memory_attention_feed_forward_hidden_size": 2048,
                                "memory_encoder_output_channels": 64}
"""The memory of every released SAM 2 / 2.1 size (Meta's sam2.1_hiera_*.yaml)."""
MEMORY_SIZES: dict[str, MemorySizes] = {"sam2-toy": {"memory_attention_num_layers": 1,
                                                     "memory_attention_feed_forward_hidden_size": 64,
                                                     "memory_encoder_output_channels": 16}}
"""Registry name -> its memory sizes where they are not the released models' (`RELEASED_MEMORY`); sam2-toy's are
what tests/backend/models/sam2_builders.py's TOY_OVERRIDES give Meta's model."""


def sam2_video_config(shape: Sam2Shape, memory: Mapping[str, int] = RELEASED_MEMORY) -> Sam2VideoConfig:
    """The `Sam2VideoConfig` of `shape` with `memory`'s sizes: the image parts as `sam2_config` (the mask decoder
    with Meta's video predictor's dynamic multimask selection), the memory widths following d_model."""
    image = sam2_config(shape)
    d, g = shape.d_model, shape.image_size // SAM2_PATCH
    return Sam2VideoConfig(
        vision_config=image.vision_config.to_dict(), prompt_encoder_config=image.prompt_encoder_config.to_dict(),
        mask_decoder_config={**image.mask_decoder_config.to_dict(), "dynamic_multimask_via_stability": True},
        image_size=shape.image_size, memory_attention_hidden_size=d, memory_encoder_hidden_size=d,
        mask_downsampler_embed_dim=d, memory_fuser_embed_dim=d, memory_fuser_intermediate_dim=4 * d,
        memory_attention_rope_feat_sizes=[g, g], **dict(memory))


class Sam2MemoryModel(Sam2VideoModel):
    """`Sam2VideoModel` with any memory width, recording the predicted IoU of every tracked frame's mask."""

    def __init__(self, config: Sam2VideoConfig) -> None:
        super().__init__(config)
        kv = int(config.memory_encoder_output_channels)
        for layer in self.memory_attention.layers:
            if layer.cross_attn_image.kv_in_dim != kv:  # transformers hard-codes 64
                layer.cross_attn_image = Sam2VideoRoPEAttention(config, kv_in_dim=kv, rope_k_repeat=True)
        self._last_iou: float = 1.0

    def _single_frame_forward(self, *args: Any, **kwargs: Any) -> Any:
        out = super()._single_frame_forward(*args, **kwargs)
        if out.iou_scores is not None:
            multimask = bool(kwargs.get("multimask_output", False))
            s = out.iou_scores[0, 0]
            self._last_iou = float(s.max() if multimask else s[0])
        return out

    def _run_single_frame_inference(self, *args: Any, **kwargs: Any) -> dict[str, Any]:
        out = super()._run_single_frame_inference(*args, **kwargs)
        out["iou_score"] = 1.0 if kwargs.get("mask_inputs") is not None else self._last_iou
        return out


# Meta name -> transformers name for the memory tensors (regex, replacement), applied in order.
_MEMORY_MAP: tuple[tuple[str, str], ...] = (
    (r"^maskmem_tpos_enc$", "memory_temporal_positional_encoding"),
    (r"^no_mem_pos_enc$", "no_memory_positional_encoding"),
    (r"^no_obj_ptr$", "no_object_pointer"),
    (r"^no_obj_embed_spatial$", "occlusion_spatial_embedding_parameter"),
    (r"^obj_ptr_tpos_proj\.", "temporal_positional_encoding_projection_layer."),
    (r"^memory_attention\.norm\.", "memory_attention.layer_norm."),
    (r"^(memory_attention\.layers\.\d+)\.norm(\d)\.", r"\1.layer_norm\2."),
    (r"^(memory_attention\.layers\.\d+\.\w+)\.out_proj\.", r"\1.o_proj."),
    (r"^memory_encoder\.pix_feat_proj\.", "memory_encoder.feature_projection."),
    (r"^memory_encoder\.out_proj\.", "memory_encoder.projection."),
    (r"^memory_encoder\.fuser\.layers\.(\d+)\.gamma$", r"memory_encoder.memory_fuser.layers.\1.scale"),
    (r"^memory_encoder\.fuser\.layers\.(\d+)\.dwconv\.", r"memory_encoder.memory_fuser.layers.\1.depthwise_conv."),
    (r"^memory_encoder\.fuser\.layers\.(\d+)\.norm\.", r"memory_encoder.memory_fuser.layers.\1.layer_norm."),
    (r"^memory_encoder\.fuser\.layers\.(\d+)\.pwconv(\d)\.",
     r"memory_encoder.memory_fuser.layers.\1.pointwise_conv\2."),
)
_DOWN = re.compile(r"^memory_encoder\.mask_downsampler\.encoder\.(\d+)\.(.*)$")
_PTR = re.compile(r"^obj_ptr_proj\.layers\.(\d+)\.(.*)$")


def convert_sam2_memory_state_dict(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Meta's SAM 2 state dict -> `Sam2VideoModel` keys: the image tensors as `convert_sam2_state_dict`, the memory
    tensors (`MEMORY_PREFIXES`) renamed (the mask downsampler's Sequential indices 3i / 3i+1 become layer i's conv /
    layer_norm and the last conv `final_conv`; the object-pointer MLP's layers proj_in / layers.* / proj_out).

    Raises:
        CheckpointError: not Meta's SAM 2 layout, or it has no video memory tensors (an image-only export).
    """
    out = convert_sam2_state_dict(state)
    memory = {k: v for k, v in state.items() if k.startswith(MEMORY_PREFIXES)}
    if not any(k.startswith("memory_attention.") for k in memory):
        raise CheckpointError("the SAM 2 checkpoint has no video memory (`memory_attention.*`): it cannot propagate "
                              "with SAM 2's memory; use Meta's full sam2*_hiera_*.pt, or propagate with mode `flow`")
    down = sorted({int(m.group(1)) for k in memory if (m := _DOWN.match(k))})
    ptr = sorted({int(m.group(1)) for k in memory if (m := _PTR.match(k))})
    for key, value in memory.items():
        new = key
        if m := _DOWN.match(key):
            i = int(m.group(1))
            new = (f"memory_encoder.mask_downsampler.final_conv.{m.group(2)}" if i == down[-1] else
                   f"memory_encoder.mask_downsampler.layers.{i // 3}.{'conv' if i % 3 == 0 else 'layer_norm'}."
                   f"{m.group(2)}")
        elif m := _PTR.match(key):
            i = int(m.group(1))
            name = "proj_in" if i == ptr[0] else "proj_out" if i == ptr[-1] else f"layers.{i - 1}"
            new = f"object_pointer_proj.{name}.{m.group(2)}"
        else:
            for pattern, repl in _MEMORY_MAP:
                new = re.sub(pattern, repl, new)
        out[new] = value
    return out


def _random_memory(handle: LoadedModel, cfg: Sam2VideoConfig, seed: int) -> Sam2MemoryModel:
    """The image model's weights, the memory modules randomly initialised (seeded, global RNG untouched)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = Sam2MemoryModel(cfg)
    own = model.state_dict()
    image = {k: v for k, v in handle.base.state_dict().items() if k in own and v.shape == own[k].shape}
    model.load_state_dict(image, strict=False)
    return model


def memory_model(handle: LoadedModel, *, seed: int = 0) -> Sam2MemoryModel:
    """SAM 2's video model for the loaded SAM 2 image model `handle`, from the same weights (eval, on its device).

    Args:
        handle: a SAM 2 model from `load_model` (Meta's `.pt`, a HF `Sam2VideoModel` directory, `random:sam2-*`).
        seed: the random init of the memory modules of a random model.

    Raises:
        ModelError: `handle` is not a SAM 2 model. (The memory is the base model's: an adapter fine-tuned on the
            image path is not used, `backend.sequences.memory.propagation_mode` refuses memory mode with one.)
        CheckpointError: its checkpoint has no video memory (an image-only `Sam2Model` directory or export).
    """
    spec = handle.spec
    if spec.family != "sam2" or spec.sam2 is None:
        raise ModelError(f"{handle.info.label} is a {spec.family} model: SAM 2's memory propagation needs a SAM 2 "
                         "model (sam2-hiera-*, a sam2*_hiera_*.pt); propagate other models with mode `flow`")
    cfg = sam2_video_config(spec.sam2, MEMORY_SIZES.get(spec.name, RELEASED_MEMORY))
    device = next(handle.base.parameters()).device
    if handle.info.kind == "random":
        return _random_memory(handle, cfg, seed).to(device).eval()
    from backend.models.loading import _fill_tied, _model_type, _read_state  # the image path's readers

    path = Path(handle.info.source)
    if path.is_dir():
        if _model_type(path) != "sam2_video":
            raise CheckpointError(f"{path} is a {_model_type(path) or 'non-SAM 2'} directory: SAM 2's memory needs a "
                                  "Sam2VideoModel directory (model_type sam2_video, e.g. facebook/sam2.1-hiera-tiny) "
                                  "or Meta's .pt; propagate with mode `flow`")
        cfg = Sam2VideoConfig.from_pretrained(str(path), local_files_only=True)
        state = _fill_tied(_read_state(path / "model.safetensors"))
    else:
        state = _read_state(path)
        if not is_sam2_meta_layout(state):
            raise CheckpointError(f"{path} is not Meta's SAM 2 checkpoint: SAM 2's memory loads from Meta's "
                                  "sam2*_hiera_*.pt or a Hugging Face Sam2VideoModel directory")
        state = _fill_tied(convert_sam2_memory_state_dict(state))
    model = Sam2MemoryModel(cfg)
    load_state(model, state, path)
    return model.to(device).eval()

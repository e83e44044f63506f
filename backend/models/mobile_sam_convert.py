"""MobileSAM's checkpoint layout (`mobile_sam.pt`: the state dict of the official `Sam` with a TinyViT encoder) ->
`backend.models.mobile_sam.MobileSamModel` keys, and the architecture read off the tensor shapes.

Pure functions over state dicts (no IO). The image encoder's keys are renamed to `backend.models.tinyvit`'s layout
and every Conv2d + BatchNorm2d pair (`<name>.c` + `<name>.bn`) is folded into one Conv2d with a bias:
w' = w * gamma / sqrt(var + eps), b' = beta - mean * gamma / sqrt(var + eps), with BatchNorm2d's eps 1e-5 (what
eval-mode BatchNorm computes). TinyViT's classifier (`norm_head`, `head`), which MobileSAM never runs, is dropped.
The neck, the prompt encoder and the mask decoder are SAM's and convert as Meta's (`meta_convert`).
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping

import torch

from backend.errors import CheckpointError
from backend.models.meta_convert import Architecture, convert_meta_state_dict
from backend.models.mobile_sam import mobile_sam_config
from backend.models.registry import MODELS
from backend.models.tinyvit import TinyVitShape

__all__ = ["is_mobile_sam_layout", "is_mobile_sam_official", "convert_mobile_sam_state_dict",
           "mobile_sam_architecture", "BN_EPS", "DROPPED"]

BN_EPS = 1e-5
"""BatchNorm2d's default eps, which MobileSAM's `Conv2d_BN` uses."""
DROPPED = ("image_encoder.norm_head.", "image_encoder.head.")
"""TinyViT's ImageNet classifier: in the checkpoint, never run by MobileSAM."""
_PRE = "image_encoder."
_OURS = "vision_encoder.backbone."
_STEM = re.compile(r"patch_embed\.seq\.(\d+)\.(c|bn)\.(.*)")
_CONV = re.compile(r"layers\.0\.blocks\.(\d+)\.(conv\d)\.(c|bn)\.(.*)")
_MERGE = re.compile(r"layers\.(\d+)\.downsample\.(conv\d)\.(c|bn)\.(.*)")
_BLOCK = re.compile(r"layers\.([123])\.blocks\.(\d+)\.(.*)")


def is_mobile_sam_official(state: Mapping[str, torch.Tensor]) -> bool:
    """True for MobileSAM's official layout (`image_encoder.patch_embed.seq.*`, `image_encoder.layers.N.blocks.*`)."""
    return f"{_PRE}patch_embed.seq.0.c.weight" in state and any(k.startswith(f"{_PRE}layers.") for k in state)


def is_mobile_sam_layout(state: Mapping[str, torch.Tensor]) -> bool:
    """True for a MobileSAM state dict, official or ours (`vision_encoder.backbone.conv_blocks.*`)."""
    return is_mobile_sam_official(state) or any(k.startswith(f"{_OURS}conv_blocks.") for k in state)


def _fold(state: Mapping[str, torch.Tensor], base: str) -> tuple[torch.Tensor, torch.Tensor]:
    """(weight, bias) of the Conv2d equal to `base`.c followed by eval-mode `base`.bn."""
    try:
        w = state[f"{base}.c.weight"]
        gamma, beta = state[f"{base}.bn.weight"], state[f"{base}.bn.bias"]
        mean, var = state[f"{base}.bn.running_mean"], state[f"{base}.bn.running_var"]
    except KeyError as e:
        raise CheckpointError(f"the MobileSAM checkpoint lacks {e.args[0]!r} (a Conv2d_BN needs c.weight and "
                              "bn.weight/bias/running_mean/running_var): it is not a complete mobile_sam.pt") from e
    scale = gamma.double() / torch.sqrt(var.double() + BN_EPS)
    weight = (w.double() * scale[:, None, None, None]).to(w.dtype)
    return weight, (beta.double() - mean.double() * scale).to(w.dtype)


def convert_mobile_sam_state_dict(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Rename (and fold) MobileSAM's official state dict to `MobileSamModel` keys.

    Raises:
        CheckpointError: not MobileSAM's layout, or a Conv2d_BN is incomplete.
    """
    if not is_mobile_sam_official(state):
        raise CheckpointError("not a MobileSAM state dict: expected `image_encoder.patch_embed.seq.0.c.weight` and "
                              "`image_encoder.layers.N.blocks.*` (the official mobile_sam.pt)")
    depths = [1 + max((int(m.group(1)) for k in state if (m := re.match(rf"{re.escape(_PRE)}layers\.{s}\.blocks\.(\d+)\.", k))),
                      default=-1) for s in range(4)]
    first = [sum(depths[1:s]) for s in range(4)]  # flat index of each attention stage's first block
    out: dict[str, torch.Tensor] = {}
    folded: dict[str, str] = {}  # official Conv2d_BN prefix -> our Conv2d prefix
    meta: dict[str, torch.Tensor] = {}
    for key, v in state.items():
        if key.startswith(DROPPED) or key.endswith("num_batches_tracked"):
            continue
        if not key.startswith(_PRE) or key.startswith(f"{_PRE}neck."):
            meta[key] = v
            continue
        k = key[len(_PRE):]
        if m := _STEM.match(k):
            folded[f"{_PRE}patch_embed.seq.{m.group(1)}"] = f"{_OURS}patch_embed.conv{1 + int(m.group(1)) // 2}"
        elif m := _CONV.match(k):
            folded[f"{_PRE}layers.0.blocks.{m.group(1)}.{m.group(2)}"] = f"{_OURS}conv_blocks.{m.group(1)}.{m.group(2)}"
        elif m := _MERGE.match(k):
            folded[f"{_PRE}layers.{m.group(1)}.downsample.{m.group(2)}"] = f"{_OURS}merges.{m.group(1)}.{m.group(2)}"
        elif m := _BLOCK.match(k):
            s, j, rest = int(m.group(1)), int(m.group(2)), m.group(3)
            n = first[s] + j
            if rest.startswith("local_conv."):
                folded[f"{_PRE}layers.{s}.blocks.{j}.local_conv"] = f"{_OURS}blocks.{n}.local_conv"
            else:
                out[f"{_OURS}blocks.{n}.{rest}"] = v
        else:
            raise CheckpointError(f"unexpected tensor {key!r} in the MobileSAM checkpoint's image encoder")
    for src, dst in folded.items():
        out[f"{dst}.weight"], out[f"{dst}.bias"] = _fold(state, src)
    return {**out, **convert_meta_state_dict(meta)}


def _need(state: Mapping[str, torch.Tensor], key: str) -> torch.Tensor:
    if key not in state:
        raise CheckpointError(f"the checkpoint has no tensor {key!r}; it is not a complete MobileSAM checkpoint")
    return state[key]


def _count(state: Mapping[str, torch.Tensor], pattern: str) -> int:
    rx = re.compile(pattern)
    return len({int(m.group(1)) for k in state if (m := rx.match(k))})


def mobile_sam_architecture(state: Mapping[str, torch.Tensor]) -> Architecture:
    """The architecture of a `MobileSamModel`-layout state dict, read from its shapes: the stage widths and depths,
    the heads and windows (an attention block's bias table has heads x window^2 entries), d_model and the decoder's
    MLP width. Not in the shapes and taken as MobileSAM's: the mergings' strides (2, 2, 1) and the 1024 px input
    (or a registered size's, where every read size matches one).

    Raises:
        CheckpointError: a needed tensor is missing or the shapes are inconsistent.
    """
    n_conv = _count(state, rf"{re.escape(_OURS)}conv_blocks\.(\d+)\.")
    n_att = _count(state, rf"{re.escape(_OURS)}blocks\.(\d+)\.")
    if n_conv == 0 or n_att == 0:
        raise CheckpointError("the checkpoint has no TinyViT blocks (`vision_encoder.backbone.conv_blocks.N` / `.blocks.N`)")
    d0 = int(_need(state, f"{_OURS}patch_embed.conv2.weight").shape[0])
    widths, heads, windows = [], [], []
    for i in range(n_att):
        widths.append(int(_need(state, f"{_OURS}blocks.{i}.attn.proj.weight").shape[0]))
        h, n_off = _need(state, f"{_OURS}blocks.{i}.attn.attention_biases").shape
        heads.append(int(h))
        windows.append(math.isqrt(int(n_off)))
    merges = [int(_need(state, f"{_OURS}merges.{s}.conv1.weight").shape[0]) for s in range(3)]
    dims = (d0, *merges)
    stage_of = []
    for w in widths:
        if w not in dims[1:]:
            raise CheckpointError(f"attention block width {w} is none of the merged widths {dims[1:]}")
        stage_of.append(1 + dims[1:].index(w))
    if stage_of != sorted(stage_of) or len(set(stage_of)) != 3:
        raise CheckpointError(f"the attention blocks' widths {widths} do not form three stages of widths {dims[1:]}")
    depths = (n_conv, *(stage_of.count(s) for s in (1, 2, 3)))
    first = {s: stage_of.index(s) for s in (1, 2, 3)}
    d_model = int(_need(state, "vision_encoder.neck.conv1.weight").shape[0])
    dec_mlp = int(_need(state, "mask_decoder.transformer.layers.0.mlp.lin1.weight").shape[0])
    expand = int(_need(state, f"{_OURS}conv_blocks.0.conv1.weight").shape[0]) / d0
    mlp_ratio = int(_need(state, f"{_OURS}blocks.0.mlp.fc1.weight").shape[0]) / widths[0]
    read = dict(dims=dims, depths=depths, heads=tuple(heads[first[s]] for s in (1, 2, 3)),
                windows=tuple(windows[first[s]] for s in (1, 2, 3)), d_model=d_model, mlp_ratio=mlp_ratio,
                expand=expand)
    for name, spec in MODELS.items():
        t = spec.tinyvit
        if t is not None and all(getattr(t, k) == v for k, v in read.items()) and spec.decoder_mlp == dec_mlp:
            return Architecture(mobile_sam_config(t, decoder_mlp=dec_mlp), False, name, spec)
    try:
        shape = TinyVitShape(**read)  # type: ignore[arg-type]
    except ValueError as e:
        raise CheckpointError(f"the MobileSAM checkpoint's shapes are inconsistent: {e}") from e
    base = MODELS["mobile-sam"]
    spec = dataclasses.replace(base, name="custom", tinyvit=shape, hidden=dims[1], blocks=n_att, heads=shape.heads[0],
                               out_channels=d_model, window=shape.windows[0], decoder_mlp=dec_mlp,
                               description=f"custom MobileSAM (TinyViT widths {dims}, depths {depths})")
    return Architecture(mobile_sam_config(shape, decoder_mlp=dec_mlp), False, None, spec)


"""Where the encoder adapters go: the attention `qkv` / `proj` Linears of every image-encoder block, for SAM's ViT
(`vision_encoder.layers.N.attn.*`), SAM 2's Hiera (`vision_encoder.backbone.blocks.N.attn.*`) and MobileSAM's TinyViT
(its attention blocks, `vision_encoder.backbone.blocks.N.attn.*`; its first stage is convolutions, with no targets).

A Hiera block that opens a stage also has a bare `proj` (`blocks.N.proj`, the stage transition's widening of the
residual) beside its `attn.proj`: the patterns here always name `attn.` so adapters never land on it. One pattern
serves both layouts (a model has only one of them), so PEFT configs need not know the family.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # torch-free at import (the method registry's regexes come from here)
    from torch import nn

    from backend.models.sam2_model import Sam2Shape

__all__ = ["BLOCKS", "block_pattern", "targets_pattern", "encoder_blocks", "hiera_target_shapes"]

BLOCKS = r"vision_encoder\.(?:layers|backbone\.blocks)"
"""The image-encoder blocks' module path (regex): SAM's ViT layers, SAM 2's Hiera blocks or TinyViT's attention blocks."""


def block_pattern(i: int, targets: tuple[str, ...]) -> str:
    """A regex of block `i`'s attention targets (e.g. ("qkv", "proj")), for PEFT's rank / alpha patterns."""
    return rf"{BLOCKS}\.{int(i)}\.attn\.(?:{'|'.join(targets)})"


def targets_pattern(targets: tuple[str, ...], blocks: list[int] | None = None) -> str:
    """A PEFT `target_modules` regex (full match) of the attention `targets` of `blocks` (None = every block)."""
    idx = r"\d+" if blocks is None else "(?:" + "|".join(str(b) for b in sorted(blocks)) + ")"
    return rf"{BLOCKS}\.{idx}\.attn\.(?:{'|'.join(targets)})"


def encoder_blocks(model: nn.Module) -> list[nn.Module]:
    """The image-encoder blocks of a SamModel / Sam2ImageModel / MobileSamModel (or the vision encoder itself), in
    order (a TinyViT's attention blocks)."""
    enc = getattr(model, "vision_encoder", model)
    backbone = getattr(enc, "backbone", None)
    return list(backbone.blocks) if backbone is not None and hasattr(backbone, "blocks") else list(enc.layers)


def hiera_target_shapes(shape: Sam2Shape) -> dict[int, dict[str, tuple[int, int]]]:
    """(in_features, out_features) of `attn.qkv` and `attn.proj` per Hiera block, from its sizes alone.

    A stage's first block reads the previous stage's width and writes its own (qkv: in d_prev, out 3 d); the
    others read and write d; `attn.proj` is d -> d everywhere."""
    out, prev = {}, shape.dims[0]
    for i, stage in enumerate(shape.stage_of_block):
        d = shape.dims[stage]
        out[i] = {"attn.qkv": (prev, 3 * d), "attn.proj": (d, d)}
        prev = d
    return out

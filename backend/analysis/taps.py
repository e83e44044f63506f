"""Forward hooks on a SAM image encoder's blocks, and which of each image's tokens enter the statistics.

A 4:3 frame resized to SAM's square input leaves its bottom rows of patches on the zero padding (with identical
position embeddings), which pulls every similarity towards 1. `select_tokens` drops the patches that lie wholly
in the padding ("valid" tokens, the default) and optionally keeps a fixed random subset of the rest.

A SAM 2 Hiera encoder's blocks differ in width and token grid from stage to stage (`block_shapes`): each block's
tokens are selected on its own grid (`Taps` takes one `TokenBatch` per grid side), and its input is SAM 2's square
resize (no padding: every token is valid). MobileSAM's TinyViT (`backend.models.tinyvit`) is staged too: its
attention blocks (`.backbone.blocks`, three stages of their own widths and grids) are the blocks tapped, its input
is SAM's padded resize, and its first stage (MBConv convolutions, no attention) is not tapped.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from backend.errors import DatasetError, ModelError
from backend.models.preprocess import InputGeometry, prepare_image

__all__ = ["find_vision_encoder", "model_label", "encoder_id", "Taps", "TokenBatch", "blocks", "encoder_geometry", "select_tokens", "token_batch", "pixels",
           "batches", "membership", "BlockShape", "block_shapes", "is_hiera", "is_staged"]


def is_staged(encoder: nn.Module) -> bool:
    """True for an encoder whose blocks change shape by stage, under `.backbone.blocks` (SAM 2's Hiera,
    MobileSAM's TinyViT)."""
    return hasattr(getattr(encoder, "backbone", None), "blocks")


def is_hiera(encoder: nn.Module) -> bool:
    """True for SAM 2's vision encoder (a Hiera backbone under `.backbone.blocks`; its input is a square resize)."""
    return is_staged(encoder) and not hasattr(encoder, "tinyvit_shape")


def find_vision_encoder(model: Any) -> nn.Module:
    """The SAM image encoder (with `.layers`) of a SamModel, a PEFT-wrapped one, or an object with `.model`."""
    seen = 0
    while seen < 4 and model is not None:
        enc = getattr(model, "vision_encoder", None)
        if isinstance(enc, nn.Module) and (hasattr(enc, "layers") or is_staged(enc)):
            return enc
        if isinstance(model, nn.Module):
            for name, mod in model.named_modules():
                if name.endswith("vision_encoder") and (hasattr(mod, "layers") or is_staged(mod)):
                    return mod
        nxt = getattr(model, "model", None)
        model, seen = (nxt if nxt is not None else getattr(model, "base", None)), seen + 1
    raise ModelError("expected a SAM model (transformers SamModel, a PEFT model around one, a LoadedModel, or an "
                     "object with a `.model` SamModel); load one with backend.models.loading.load_model")


def model_label(model: Any) -> str:
    """Registry name of a model, prefixed `random:` unless it carries pretrained weights."""
    info = getattr(model, "info", None)  # a backend.models.handle.LoadedModel knows what it is
    if info is not None and hasattr(info, "kind"):
        return info.name if info.kind != "random" else f"random:{info.name}"
    base = model
    for _ in range(4):
        if hasattr(base, "repsam_spec") or not hasattr(base, "model"):
            break
        base = base.model
    spec = getattr(base, "repsam_spec", None)
    if spec is None:
        for m in (base.modules() if isinstance(base, nn.Module) else ()):
            spec = getattr(m, "repsam_spec", None)
            if spec is not None:
                base = m
                break
    name = spec.name if spec is not None else type(base).__name__
    return name if getattr(base, "repsam_pretrained", False) else f"random:{name}"


def encoder_id(encoder: nn.Module) -> int:
    """An id of the encoder's identity and weights version (in-place weight changes give a new id)."""
    return hash((id(encoder), sum(int(p._version) for p in encoder.parameters())))


def blocks(encoder: nn.Module) -> list[nn.Module]:
    """The encoder's transformer blocks in order (SAM's ViT layers, SAM 2's Hiera blocks, TinyViT's attention blocks)."""
    return list(encoder.backbone.blocks) if is_staged(encoder) else list(encoder.layers)


@dataclass(frozen=True)
class BlockShape:
    """What one block outputs: `width` channels on a `grid` x `grid` token grid, in Hiera stage `stage` (0 for
    every block of a plain ViT)."""

    width: int
    grid: int
    stage: int


def block_shapes(encoder: nn.Module) -> list[BlockShape]:
    """Every block's output shape, in order. A Hiera stage's first block pools its input (grid / 2 from stage 2
    on) and widens it (x 2), so the blocks of one stage share a shape. A TinyViT says its blocks' shapes."""
    if hasattr(encoder, "block_shapes"):  # MobileSAM's TinyViT: stages 1-3 are its attention stages
        return [BlockShape(w, g, s) for w, g, s in encoder.block_shapes()]  # TinyViT's own stage numbers
    if not is_staged(encoder):
        cfg = encoder.config
        return [BlockShape(int(cfg.hidden_size), cfg.image_size // cfg.patch_size, 0)] * len(blocks(encoder))
    b = encoder.backbone.config
    grid0 = int(b.image_size[0]) // int(b.patch_stride[0])
    out = []
    for stage, n in enumerate(b.blocks_per_stage):
        pooled = min(stage, int(b.num_query_pool_stages))
        out += [BlockShape(int(b.embed_dim_per_stage[stage]), grid0 // int(b.query_stride[0]) ** pooled, stage)] * n
    return out


def encoder_geometry(encoder: nn.Module) -> tuple[int, int, int, int, torch.device]:
    """(input side px, patch size px, tokens per image, hidden width, device) of a SAM vision encoder (for a
    Hiera: of its first stage; `block_shapes` has every block's)."""
    device = next(encoder.parameters()).device
    if is_staged(encoder):
        first = block_shapes(encoder)[0]
        size = int(getattr(encoder, "input_size", 0)) or int(encoder.backbone.config.image_size[0])
        return size, size // first.grid, first.grid ** 2, first.width, device
    cfg = encoder.config
    grid = cfg.image_size // cfg.patch_size
    return cfg.image_size, cfg.patch_size, grid * grid, cfg.hidden_size, device


def select_tokens(geo: InputGeometry, patch: int, *, tokens: str, keep: int | None, seed: int, stream: int,
                  image: int) -> np.ndarray:
    """Sorted token indices (row-major on the patch grid) of one image that enter the statistics.

    Args:
        geo: the image's resize geometry (`backend.models.preprocess.geometry`).
        patch: patch side in input pixels.
        tokens: "valid" drops patches that lie wholly in the padding (rows >= ceil(h'/patch) or columns
            >= ceil(w'/patch) for the resized h' x w'); "all" keeps every patch.
        keep: at most this many tokens, a fixed random subset per (seed, stream, image); None = all.
    """
    grid = geo.image_size // patch
    if tokens == "valid":
        rows, cols = (min(grid, math.ceil(s / patch)) for s in geo.resized_hw)
        idx = (np.arange(rows)[:, None] * grid + np.arange(cols)[None, :]).ravel()
    elif tokens == "all":
        idx = np.arange(grid * grid)
    else:
        raise ValueError(f"tokens must be 'valid' or 'all', got {tokens!r}")
    if keep is not None and keep < len(idx):
        idx = np.sort(np.random.default_rng([seed, stream, image]).choice(idx, size=keep, replace=False))
    return idx


class TokenBatch:
    """Token indices [B, k] of a batch (padded) and their mask [B, k] (None when nothing is padded or dropped)."""

    __slots__ = ("index", "mask")

    def __init__(self, index: torch.Tensor | None, mask: torch.Tensor | None) -> None:
        self.index, self.mask = index, mask


def token_batch(selections: Sequence[np.ndarray], n_tokens: int) -> TokenBatch:
    """Stack per-image selections; pads shorter ones (index 0, mask 0). All tokens of all images -> no index."""
    if all(len(s) == n_tokens for s in selections):
        return TokenBatch(None, None)
    k = max(len(s) for s in selections)
    index = torch.zeros(len(selections), k, dtype=torch.long)
    mask = torch.zeros(len(selections), k, dtype=torch.float64)
    for i, s in enumerate(selections):
        index[i, :len(s)] = torch.from_numpy(np.asarray(s, dtype=np.int64))
        mask[i, :len(s)] = 1.0
    return TokenBatch(index, None if bool(mask.all()) else mask)


def pixels(frames: Sequence, indices: Sequence[int], image_size: int, *,
           square: bool = False) -> tuple[torch.Tensor, list[InputGeometry]]:
    """The model inputs float32 [B, 3, S, S] of frames[indices] and each image's resize geometry (`square`: SAM 2's
    square resize)."""
    out, geos = [], []
    for i in indices:
        rgb = getattr(frames[int(i)], "rgb", None)
        if rgb is None:
            raise DatasetError(f"item {i} of the dataset has no .rgb image")
        x, geo = prepare_image(rgb, image_size, square=square)
        out.append(x)
        geos.append(geo)
    return torch.stack(out), geos


class Taps:
    """Forward hooks on every block; each call hands (block, tokens [B, k, p], mask [B, k] | None) to `sink`.

    `tokens` is the current batch's selection: one `TokenBatch`, or {grid side: TokenBatch} for an encoder whose
    blocks have different grids (Hiera), each block then taking its own grid's."""

    def __init__(self, encoder: nn.Module, sink: Callable[[int, torch.Tensor, torch.Tensor | None], None]) -> None:
        self.sink = sink
        self.tokens: TokenBatch | Mapping[int, TokenBatch] = TokenBatch(None, None)
        self.grids = [s.grid for s in block_shapes(encoder)]
        self.handles = [b.register_forward_hook(self._hook(i)) for i, b in enumerate(blocks(encoder))]

    def _hook(self, layer: int):
        def hook(module, args, output):
            h = output[0] if isinstance(output, (tuple, list)) else output
            tok = h.reshape(h.shape[0], -1, h.shape[-1])
            sel = self.tokens[self.grids[layer]] if isinstance(self.tokens, Mapping) else self.tokens
            if sel.index is not None:
                tok = torch.gather(tok, 1, sel.index[:, :, None].to(tok.device).expand(-1, -1, tok.shape[-1]))
            self.sink(layer, tok, sel.mask)
        return hook

    def close(self) -> None:
        for h in self.handles:
            h.remove()


def batches(order: np.ndarray, size: int) -> Iterator[np.ndarray]:
    """Consecutive chunks of `order` of at most `size`."""
    for i in range(0, len(order), size):
        yield order[i:i + size]


def membership(subsets: Sequence[np.ndarray], batch: np.ndarray) -> torch.Tensor:
    """[R, B] float64: 1 where subset r contains image batch[b]."""
    return torch.tensor(np.stack([np.isin(batch, s) for s in subsets]).astype(np.float64))

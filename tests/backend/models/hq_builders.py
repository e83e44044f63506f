"""The official HQ-SAM (SysCV's `segment-anything-hq`) at any size with random weights, for the parity tests."""

from __future__ import annotations

import importlib
import importlib.util
import sys
import types

import pytest
import torch

from tests.backend.models.sam_builders import build_meta_sam

_OFFICIAL: list[types.SimpleNamespace] = []  # the imported modules, once per process
TINY_HQ = dict(embed=64, depth=2, heads=2, image=128, patch=16, window=4, out=32, global_attn=(1,), dec_mlp=64)


def import_hq_modeling() -> types.SimpleNamespace:
    """The modules of `segment_anything_hq.modeling` that HQ-SAM's ViT models use, imported without the package
    __init__ files: the top one pulls in torchvision (image transforms, mask generator), `modeling`'s pulls in timm
    (for the TinyViT of Light HQ-SAM); neither is installed here, and neither is needed by this code."""
    if _OFFICIAL:
        return _OFFICIAL[0]
    spec = importlib.util.find_spec("segment_anything_hq")
    if spec is None or spec.submodule_search_locations is None:
        pytest.skip("test dependency `segment-anything-hq` (the official HQ-SAM code) is not installed")
    root = list(spec.submodule_search_locations)[0]
    for name, path in (("segment_anything_hq", root), ("segment_anything_hq.modeling", f"{root}/modeling")):
        if name not in sys.modules:
            pkg = types.ModuleType(name)
            pkg.__path__ = [path]
            sys.modules[name] = pkg
    mods = {n: importlib.import_module(f"segment_anything_hq.modeling.{n}")
            for n in ("sam", "image_encoder", "prompt_encoder", "mask_decoder_hq", "transformer")}
    _OFFICIAL.append(types.SimpleNamespace(Sam=mods["sam"].Sam, ImageEncoderViT=mods["image_encoder"].ImageEncoderViT,
                                 PromptEncoder=mods["prompt_encoder"].PromptEncoder,
                                 MaskDecoderHQ=mods["mask_decoder_hq"].MaskDecoderHQ,
                                 TwoWayTransformer=mods["transformer"].TwoWayTransformer))
    return _OFFICIAL[0]


def build_official_hq(*, embed: int, depth: int, heads: int, image: int, patch: int, window: int, out: int,
                      global_attn: tuple[int, ...], dec_mlp: int = 2048, device: str = "cpu", seed: int = 0):
    """The official HQ-SAM `Sam` (as `build_sam_vit_*` assembles it, at any size), random weights: its own init,
    then every tensor perturbed so that zero-initialised ones (pos_embed, rel_pos) matter too."""
    return build_meta_sam(embed=embed, depth=depth, heads=heads, image=image, patch=patch, window=window, out=out,
                          global_attn=global_attn, dec_mlp=dec_mlp, device=device, seed=seed,
                          modeling=import_hq_modeling(), hq=True)


def official_decode(sam, pixels: torch.Tensor, *, points=None, labels=None, box=None, mask=None,
                    multimask: bool = True, hq_token_only: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """What the official `SamPredictor.predict_torch` computes for model-input pixels float[1, 3, S, S] and
    prompts in model-input pixels: (low-res logits float[1, 1, 4g, 4g], predicted IoU float[1, 1])."""
    emb, interm = sam.image_encoder(pixels)
    sparse, dense = sam.prompt_encoder(points=(points, labels) if points is not None else None, boxes=box, masks=mask)
    return sam.mask_decoder(image_embeddings=emb, image_pe=sam.prompt_encoder.get_dense_pe(),
                            sparse_prompt_embeddings=sparse, dense_prompt_embeddings=dense,
                            multimask_output=multimask, hq_token_only=hq_token_only, interm_embeddings=interm)

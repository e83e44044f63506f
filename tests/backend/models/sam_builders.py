"""Builders shared by the model tests: frames, Meta's own tiny SAM (random weights), file damage."""

from __future__ import annotations

import importlib.util
import sys
import types
from functools import partial
from pathlib import Path

import numpy as np
import pytest
import torch

from backend.data.frame import CameraIntrinsics, RGBDFrame

TINY_META = dict(embed=64, depth=2, heads=2, image=128, patch=16, window=4, out=32, global_attn=(1,), dec_mlp=64)


def make_frame(h: int = 96, w: int = 128, seed: int = 0) -> RGBDFrame:
    """A frame with a bright square object on a textured background, depth 1 m with a hole."""
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 80, (h, w, 3), dtype=np.uint8)
    inst = np.zeros((h, w), np.int32)
    inst[h // 4: h // 2, w // 4: w // 2] = 1
    rgb[inst == 1] = (220, 200, 40)
    depth = np.ones((h, w), np.float32)
    depth[inst == 1] = 0.7
    depth[:4, :4] = 0.0
    return RGBDFrame(rgb, depth, CameraIntrinsics(100.0, 100.0, w / 2, h / 2, w, h), inst)


def import_meta_modeling():
    """Meta's `segment_anything.modeling` (pure python), imported without the package's __init__, which pulls in
    torchvision for its image transforms (not installed here, and not needed by the modeling code)."""
    if "segment_anything.modeling" in sys.modules:
        return sys.modules["segment_anything.modeling"]
    spec = importlib.util.find_spec("segment_anything")
    if spec is None or spec.submodule_search_locations is None:
        pytest.skip("test dependency `segment-anything` (Meta's SAM code) is not installed")
    if "segment_anything" not in sys.modules:
        pkg = types.ModuleType("segment_anything")
        pkg.__path__ = list(spec.submodule_search_locations)
        sys.modules["segment_anything"] = pkg
    return importlib.import_module("segment_anything.modeling")


def build_meta_sam(*, embed: int, depth: int, heads: int, image: int, patch: int, window: int, out: int,
                   global_attn: tuple[int, ...], dec_mlp: int = 2048, device: str = "cpu", seed: int = 0,
                   modeling=None, hq: bool = False):
    """Meta's `Sam` at any size, random weights (its own init, then every tensor perturbed so nothing is trivial).

    `modeling`: the package's modeling module to build from (default Meta's); `hq`: HQ-SAM's `MaskDecoderHQ` (which
    also takes the ViT width) instead of SAM's `MaskDecoder`."""
    m = modeling or import_meta_modeling()
    grid = image // patch
    decoder = (lambda **kw: m.MaskDecoderHQ(vit_dim=embed, **kw)) if hq else m.MaskDecoder
    with torch.device(device):
        torch.manual_seed(seed)
        parts = dict(
            image_encoder=m.ImageEncoderViT(
                depth=depth, embed_dim=embed, img_size=image, mlp_ratio=4,
                norm_layer=partial(torch.nn.LayerNorm, eps=1e-6), num_heads=heads, patch_size=patch, qkv_bias=True,
                use_rel_pos=True, global_attn_indexes=list(global_attn), window_size=window, out_chans=out),
            prompt_encoder=m.PromptEncoder(embed_dim=out, image_embedding_size=(grid, grid),
                                           input_image_size=(image, image), mask_in_chans=16),
            mask_decoder=decoder(num_multimask_outputs=3, transformer=m.TwoWayTransformer(
                depth=2, embedding_dim=out, mlp_dim=dec_mlp, num_heads=8), transformer_dim=out, iou_head_depth=3,
                iou_head_hidden_dim=out),
        )
    if device == "meta":
        return parts
    sam = m.Sam(**parts).eval()
    with torch.no_grad():
        g = torch.Generator().manual_seed(seed + 1)
        for p in sam.parameters():  # SAM zero-inits pos_embed / rel_pos: make every tensor informative
            p.add_(0.05 * torch.randn(p.shape, generator=g))
    return sam


def truncate(path: Path, keep: float = 0.5) -> Path:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    return path

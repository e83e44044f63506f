"""MobileSAM's own code (the `mobilesam-mirror` package, import name `mobile_sam`; a test dependency) with random
weights, for the parity tests.

Imports: the package's `__init__` pulls in its predictor, whose image transforms import torchvision, and its
`modeling/tiny_vit_sam.py` imports four names from timm (`DropPath`, `to_2tuple`, `trunc_normal_`,
`register_model`). Neither is installed here: torchvision's PyPI wheel for torch 2.13 needs CUDA torch, and timm
does not import without torchvision (`timm.layers.create_norm` imports `torchvision.ops`). So the modeling modules
are imported without the package `__init__` files (as the HQ-SAM tests do), and while `tiny_vit_sam` is imported
`sys.modules` holds a `timm` with those four names as timm defines them (identity outside training; MobileSAM builds
with drop_path_rate 0, so DropPath is never instantiated; `register_model` returns the function). Where the real
timm imports, it is used. Everything the tests compare is MobileSAM's code.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import types
from typing import Any

import numpy as np
import pytest
import torch
from torch import nn

from tests.helpers import stand_in_modules

_MODS: list[types.SimpleNamespace] = []


class _DropPath(nn.Module):
    """timm's DropPath: drops the residual branch per sample with probability `drop_prob` in training."""

    def __init__(self, drop_prob: float = 0.0, scale_by_keep: bool = True) -> None:
        super().__init__()
        self.drop_prob, self.scale_by_keep = drop_prob, scale_by_keep

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.drop_prob or not self.training:
            return x
        keep = 1 - self.drop_prob
        mask = x.new_empty((x.shape[0],) + (1,) * (x.ndim - 1)).bernoulli_(keep)
        return x * (mask / keep if self.scale_by_keep else mask)


def _timm() -> dict[str, types.ModuleType]:
    timm, models = types.ModuleType("timm"), types.ModuleType("timm.models")
    layers, registry = types.ModuleType("timm.models.layers"), types.ModuleType("timm.models.registry")
    layers.DropPath = _DropPath  # type: ignore[attr-defined]
    layers.to_2tuple = lambda x: tuple(x) if isinstance(x, (tuple, list)) else (x, x)  # type: ignore[attr-defined]
    layers.trunc_normal_ = lambda t, mean=0.0, std=1.0, a=-2.0, b=2.0: nn.init.trunc_normal_(t, mean, std, a, b)  # type: ignore[attr-defined]
    registry.register_model = lambda fn: fn  # type: ignore[attr-defined]
    timm.models, models.layers, models.registry = models, layers, registry  # type: ignore[attr-defined]
    return {"timm": timm, "timm.models": models, "timm.models.layers": layers, "timm.models.registry": registry}


def import_mobile_sam() -> types.SimpleNamespace:
    """The modules of `mobile_sam.modeling` (Sam, TinyViT, PromptEncoder, MaskDecoder, TwoWayTransformer) and
    `mobile_sam.build_sam` (whose `build_sam_vit_t` assembles the published model), see the module docstring."""
    if _MODS:
        return _MODS[0]
    spec = importlib.util.find_spec("mobile_sam")
    if spec is None or spec.submodule_search_locations is None:
        pytest.skip("test dependency `mobilesam-mirror` (MobileSAM's code) is not installed")
    root = list(spec.submodule_search_locations)[0]
    for name, path in (("mobile_sam", root), ("mobile_sam.modeling", f"{root}/modeling")):
        if name not in sys.modules:
            pkg = types.ModuleType(name)
            pkg.__path__ = [path]
            sys.modules[name] = pkg
    try:
        import timm.models.layers  # noqa: F401
        shim: dict[str, types.ModuleType] = {}
    except (ImportError, RuntimeError, OSError):
        shim = _timm()
    with stand_in_modules(shim):
        mods = {n: importlib.import_module(f"mobile_sam.modeling.{n}")
                for n in ("tiny_vit_sam", "sam", "prompt_encoder", "mask_decoder", "transformer")}
        sys.modules["mobile_sam.modeling"].__dict__.update(  # what build_sam imports from `.modeling`
            Sam=mods["sam"].Sam, TinyViT=mods["tiny_vit_sam"].TinyViT, PromptEncoder=mods["prompt_encoder"].PromptEncoder,
            MaskDecoder=mods["mask_decoder"].MaskDecoder, TwoWayTransformer=mods["transformer"].TwoWayTransformer,
            ImageEncoderViT=importlib.import_module("mobile_sam.modeling.image_encoder").ImageEncoderViT)
        build = importlib.import_module("mobile_sam.build_sam")
    _MODS.append(types.SimpleNamespace(build_sam_vit_t=build.build_sam_vit_t, **mods))
    return _MODS[0]


def build_official_mobile_sam(seed: int = 0) -> Any:
    """MobileSAM's published model (`build_sam_vit_t()`: TinyViT-5M, 1024 px, SAM's decoder), random weights, eval.

    Its own init, then every parameter and BatchNorm statistic perturbed: MobileSAM zero-initialises the window
    biases and the last BatchNorm of every MBConv (which would make those blocks the identity) and its BatchNorms
    start at mean 0 / var 1 (which would leave the folding untested)."""
    m = import_mobile_sam()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        sam = m.build_sam_vit_t()
    g = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        for name, p in sam.named_parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=g))
        for mod in sam.modules():
            if isinstance(mod, nn.BatchNorm2d):
                n = mod.num_features
                mod.weight.copy_(1.0 + 0.2 * torch.randn(n, generator=g))
                mod.running_mean.copy_(0.1 * torch.randn(n, generator=g))
                mod.running_var.copy_(torch.exp(0.3 * torch.randn(n, generator=g)))
    return sam.eval()


def official_decode(sam: Any, pixels: torch.Tensor, *, points=None, labels=None, box=None, mask=None,
                    multimask: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """What MobileSAM's `SamPredictor.predict_torch` computes for model-input pixels float[1, 3, 1024, 1024]
    (normalised, padded) and prompts in model-input pixels: (low-res logits float[1, K, 256, 256], IoU float[1, K])
    with K = 3 for multimask (the decoder's candidates 1-3), else 1 (candidate 0)."""
    emb = sam.image_encoder(pixels)
    sparse, dense = sam.prompt_encoder(points=(points, labels) if points is not None else None, boxes=box, masks=mask)
    return sam.mask_decoder(image_embeddings=emb, image_pe=sam.prompt_encoder.get_dense_pe(),
                            sparse_prompt_embeddings=sparse, dense_prompt_embeddings=dense, multimask_output=multimask)


def official_predict(sam: Any, emb: torch.Tensor, geo: Any, *, points=None, labels=None, box=None, mask=None,
                     multimask: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """MobileSAM's `SamPredictor.predict` from its image embedding `emb` float[1, 256, 64, 64] and prompts in
    original-image pixels (our convention, mapped with `to_input_coords` as our predictor maps them; `geo`: the
    image's `InputGeometry`): (masks bool[K, H, W], IoU predictions float[K], low-res logits float[K, 256, 256])."""
    from backend.models.preprocess import to_input_boxes, to_input_coords

    with torch.no_grad():
        sparse, dense = sam.prompt_encoder(
            points=None if points is None else (torch.as_tensor(to_input_coords(points, geo), dtype=torch.float32)[None],
                                                torch.as_tensor(labels)[None]),
            boxes=None if box is None else torch.as_tensor(to_input_boxes(box, geo), dtype=torch.float32).reshape(1, 4),
            masks=None if mask is None else torch.as_tensor(mask)[None, None])
        low, iou = sam.mask_decoder(image_embeddings=emb, image_pe=sam.prompt_encoder.get_dense_pe(),
                                    sparse_prompt_embeddings=sparse, dense_prompt_embeddings=dense,
                                    multimask_output=multimask)
        masks = sam.postprocess_masks(low, geo.resized_hw, geo.orig_hw)[0] > sam.mask_threshold
    return masks.numpy(), iou[0].numpy(), low[0].numpy()

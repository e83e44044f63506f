"""Meta's own SAM 2 (the `sam2` package, a dev dependency) at test size with random weights, for parity tests.

The model is Meta's `SAM2Base` built by hydra from Meta's own `sam2.1_hiera_t.yaml` with the sizes of the registry's
`sam2-toy` written over it (`TOY_OVERRIDES`): the same classes and code paths as a released checkpoint's.

torchvision: Meta's image predictor imports three image transforms from it (`ToTensor`, `Resize`, `Normalize`) and
nothing else. torchvision's PyPI wheel for torch 2.13 is built against CUDA and does not import with this project's
CPU torch, so when it cannot be imported, `_torchvision_transforms()` provides those three as torchvision defines them
for tensors (uint8 HWC -> float CHW / 255; bilinear resize with antialias, align_corners=False; (x - mean) / std),
registered only while Meta's predictor module is imported. Everything else is Meta's code.
"""

from __future__ import annotations

import importlib
import os
import types
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from tests.helpers import stand_in_modules

TOY_OVERRIDES: dict[str, Any] = {
    "image_size": 256,
    "image_encoder.trunk.embed_dim": 16,
    "image_encoder.trunk.stages": [1, 1, 2, 1],
    "image_encoder.trunk.global_att_blocks": [3],
    "image_encoder.neck.d_model": 32,
    "image_encoder.neck.position_encoding.num_pos_feats": 32,
    "image_encoder.neck.backbone_channel_list": [128, 64, 32, 16],
    "memory_attention.d_model": 32,
    "memory_attention.num_layers": 1,
    "memory_attention.layer.d_model": 32,
    "memory_attention.layer.dim_feedforward": 64,
    "memory_attention.layer.self_attention.embedding_dim": 32,
    "memory_attention.layer.self_attention.feat_sizes": [16, 16],
    "memory_attention.layer.cross_attention.embedding_dim": 32,
    "memory_attention.layer.cross_attention.feat_sizes": [16, 16],
    "memory_attention.layer.cross_attention.kv_in_dim": 16,
    "memory_encoder.out_dim": 16,
    "memory_encoder.in_dim": 32,
    "memory_encoder.position_encoding.num_pos_feats": 16,
    "memory_encoder.mask_downsampler.embed_dim": 32,
    "memory_encoder.fuser.layer.dim": 32,
}
"""Meta's config keys (under `model`) and the values that make it the registry's `sam2-toy`."""


class _ToTensor:
    def __call__(self, pic: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(pic)).permute(2, 0, 1).float().div(255.0)


class _Resize(nn.Module):
    def __init__(self, size: tuple[int, int]) -> None:
        super().__init__()
        self.size = [int(size[0]), int(size[1])]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        batched = x.dim() == 4
        y = x if batched else x.unsqueeze(0)
        y = F.interpolate(y, size=self.size, mode="bilinear", align_corners=False, antialias=True)
        return y if batched else y.squeeze(0)


class _Normalize(nn.Module):
    def __init__(self, mean: tuple[float, ...], std: tuple[float, ...]) -> None:
        super().__init__()
        self.register_buffer("mean", torch.tensor(mean).view(-1, 1, 1))
        self.register_buffer("std", torch.tensor(std).view(-1, 1, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std


def _torchvision_transforms() -> types.ModuleType:
    mod = types.ModuleType("torchvision.transforms")
    mod.ToTensor, mod.Resize, mod.Normalize = _ToTensor, _Resize, _Normalize  # type: ignore[attr-defined]
    return mod


def import_meta(module: str) -> types.ModuleType:
    """Import a module of Meta's `sam2` package (e.g. `sam2.sam2_image_predictor`), see the module docstring."""
    try:
        import torchvision.transforms  # noqa: F401
        return importlib.import_module(module)
    except (ImportError, RuntimeError, OSError):
        pass
    tv = types.ModuleType("torchvision")
    tv.transforms = _torchvision_transforms()  # type: ignore[attr-defined]
    with stand_in_modules({"torchvision": tv, "torchvision.transforms": tv.transforms}):  # type: ignore[attr-defined]
        return importlib.import_module(module)


def build_meta_sam2(seed: int = 0, *, video: bool = False, config: str = "sam2.1_hiera_t.yaml",
                    overrides: dict[str, Any] | None = TOY_OVERRIDES) -> torch.nn.Module:
    """Meta's SAM2Base (SAM2VideoPredictor with `video`) of the `sam2-toy` sizes (`overrides=None`: `config`'s own
    sizes, e.g. the released Hiera-tiny), random weights (seeded), eval.

    Random init as Meta's modules do it, except that every parameter is redrawn ~N(0, 0.2) (norm weights around
    1): Meta initialises several embeddings to zeros, which would leave parts of the decoder untested."""
    import sam2
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    cfg = OmegaConf.load(os.path.join(os.path.dirname(sam2.__file__), "configs/sam2.1", config))
    for key, value in (overrides or {}).items():
        OmegaConf.update(cfg.model, key, value)
    if video:
        import_meta("sam2.sam2_video_predictor")
        cfg.model._target_ = "sam2.sam2_video_predictor.SAM2VideoPredictor"
        OmegaConf.update(cfg.model, "sam_mask_decoder_extra_args", {
            "dynamic_multimask_via_stability": True, "dynamic_multimask_stability_delta": 0.05,
            "dynamic_multimask_stability_thresh": 0.98}, force_add=True)
        OmegaConf.update(cfg.model, "binarize_mask_from_pts_for_mem_enc", True, force_add=True)
        OmegaConf.update(cfg.model, "fill_hole_area", 0, force_add=True)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = instantiate(cfg.model, _recursive_=True)
        with torch.no_grad():
            for name, p in model.named_parameters():
                if p.dim() == 1 and ("norm" in name or name.endswith(".weight") and "norm" in name):
                    p.copy_(1.0 + 0.1 * torch.randn_like(p))
                else:
                    p.copy_(0.2 * torch.randn_like(p))
    return model.eval()


def meta_image_predictor(model: torch.nn.Module) -> Any:
    """Meta's `SAM2ImagePredictor` on `model` (its feature-map sizes, written for 1024 px, set to the model's)."""
    pred = import_meta("sam2.sam2_image_predictor").SAM2ImagePredictor(model)
    g = model.image_size // 16
    pred._bb_feat_sizes = [(4 * g, 4 * g), (2 * g, 2 * g), (g, g)]
    return pred

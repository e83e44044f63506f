"""Meta's own SAM predictor (the `segment-anything` package) on the same ViT-B weights as ours, for bench_backends.py.

`meta_vit_b(handle)` builds Meta's `sam_model_registry['vit_b']()` (its random init, every tensor then perturbed so
nothing is zero), copies those weights into our `SamModel` through `backend.models.meta_convert` (strict: every key
on both sides), and returns Meta's `SamPredictor`, whose `set_image` (Meta's resize, normalisation, padding and
encoder) is the goal's reference (issue #39: our ViT-B embedding in at most half its time on the same machine).

torchvision is not installed here (PyPI's wheel needs CUDA torch; scripts/setup.sh). Meta's predictor imports it
only for `resize(to_pil_image(image), size)` in `ResizeLongestSide.apply_image`; on a uint8 numpy image that is
torchvision's PIL path: `PIL.Image.fromarray`, then `Image.resize((w, h), BILINEAR)`. When torchvision is missing,
`_torchvision_pil_functions` provides exactly those two functions, so Meta's code runs unchanged; its modules are
imported without the package `__init__` (which also pulls in the automatic mask generator's torchvision.ops), as
tests/backend/models/sam_builders.py does.
"""

from __future__ import annotations

import importlib.util
import sys
import types
from typing import Any

import numpy as np
import torch

from backend.models.meta_convert import convert_meta_state_dict

__all__ = ["meta_vit_b"]


def _torchvision_pil_functions() -> None:
    """Register `torchvision.transforms.functional` with torchvision's PIL-image `resize` and `to_pil_image`, when
    torchvision itself is not installed (a real torchvision is always used as it is)."""
    if importlib.util.find_spec("torchvision") is not None or "torchvision" in sys.modules:
        return
    from PIL import Image

    def to_pil_image(pic: np.ndarray) -> Image.Image:
        """uint8[H, W, 3] -> PIL RGB image (torchvision's numpy branch for 3-channel uint8)."""
        return Image.fromarray(np.ascontiguousarray(pic), mode="RGB")

    def resize(img: Image.Image, size: list[int] | tuple[int, int]) -> Image.Image:
        """PIL image -> PIL image of (height, width) `size`, bilinear (torchvision's default for PIL input)."""
        h, w = size
        return img.resize((int(w), int(h)), Image.BILINEAR)

    tv, tr, fn = (types.ModuleType(n) for n in ("torchvision", "torchvision.transforms",
                                                 "torchvision.transforms.functional"))
    fn.resize, fn.to_pil_image = resize, to_pil_image
    tv.transforms, tr.functional = tr, fn
    sys.modules.update({"torchvision": tv, "torchvision.transforms": tr, "torchvision.transforms.functional": fn})


def meta_vit_b(base: torch.nn.Module, seed: int = 0) -> Any:
    """Meta's `SamPredictor` on a random ViT-B, after loading the same weights into `base` (our ViT-B `SamModel`).

    Args:
        base: a transformers `SamModel` with SAM ViT-B shapes (e.g. `load_model("random:sam-vit-b").base`);
            its weights are replaced by Meta's (strict load: raises if any key or shape differs).
        seed: Meta's init and the perturbation.

    Raises:
        ImportError: the `segment-anything` package is not installed (scripts/setup.sh installs it).
    """
    _torchvision_pil_functions()
    spec = importlib.util.find_spec("segment_anything")
    if spec is None or spec.submodule_search_locations is None:
        raise ImportError("Meta's `segment-anything` package is not installed: run scripts/setup.sh")
    if "segment_anything" not in sys.modules:  # the package without its __init__ (see the module docstring)
        pkg = types.ModuleType("segment_anything")
        pkg.__path__ = list(spec.submodule_search_locations)
        sys.modules["segment_anything"] = pkg
    sam_model_registry = importlib.import_module("segment_anything.build_sam").sam_model_registry
    SamPredictor = importlib.import_module("segment_anything.predictor").SamPredictor  # noqa: N806

    torch.manual_seed(seed)
    sam = sam_model_registry["vit_b"]().eval()
    with torch.no_grad():
        g = torch.Generator().manual_seed(seed + 1)
        for p in sam.parameters():  # SAM zero-inits pos_embed / rel_pos: make every tensor informative
            p.add_(0.02 * torch.randn(p.shape, generator=g))
    base.load_state_dict(convert_meta_state_dict(sam.state_dict()), strict=True)
    return SamPredictor(sam)

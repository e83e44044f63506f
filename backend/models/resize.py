"""Changing a SAM's input size: interpolate the tensors whose shape depends on the image-embedding grid.

A SAM image encoder has two such tensors: the absolute position embedding `vision_encoder.pos_embed`
(float[1, G, G, C], G = image_size / patch) and, in each global-attention block, the relative-position tables
`attn.rel_pos_h` / `attn.rel_pos_w` (float[2G - 1, head_dim]). Windowed blocks' tables depend on the window only,
and the prompt encoder and mask decoder are resolution-free (points are encoded in normalised coordinates).
ViTDet and SAM interpolate the same tensors when they run a pretrained encoder at another size.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from backend.errors import CheckpointError

__all__ = ["resize_grid_tensors", "at_input_size"]


def _resize_pos_embed(v: torch.Tensor, shape: tuple[int, ...]) -> torch.Tensor:
    """float[1, g, g, C] -> float[1, G, G, C], bicubic over the grid."""
    x = v.detach().float().permute(0, 3, 1, 2)
    x = F.interpolate(x, size=(shape[1], shape[2]), mode="bicubic", align_corners=False)
    return x.permute(0, 2, 3, 1).to(v.dtype).contiguous()


def _resize_rel_pos(v: torch.Tensor, shape: tuple[int, ...]) -> torch.Tensor:
    """float[2g - 1, D] -> float[2G - 1, D], linear over relative distance (as SAM's get_rel_pos does)."""
    x = v.detach().float().T[None]  # [1, D, 2g-1]
    x = F.interpolate(x, size=shape[0], mode="linear", align_corners=False)
    return x[0].T.to(v.dtype).contiguous()


def resize_grid_tensors(state: dict[str, torch.Tensor], target: dict[str, torch.Tensor]
                        ) -> tuple[dict[str, torch.Tensor], list[str]]:
    """A copy of `state` whose grid-dependent tensors are interpolated to the shapes in `target`.

    Args:
        state: a SAM state dict (transformers key names) trained at one input size.
        target: the state dict (or any mapping key -> tensor of the wanted shape) of the same architecture built
            at the new input size.

    Returns:
        (new state, the keys that were interpolated). Tensors of equal shape are returned unchanged.

    Raises:
        CheckpointError: a tensor other than a position embedding or relative-position table differs in shape
            (then the architectures differ, not only their input size).
    """
    out: dict[str, torch.Tensor] = {}
    changed: list[str] = []
    for k, v in state.items():
        want = tuple(target[k].shape) if k in target else tuple(v.shape)
        if tuple(v.shape) == want:
            out[k] = v
        elif k.endswith("pos_embed") and v.dim() == 4 and len(want) == 4 and want[3] == v.shape[3]:
            out[k] = _resize_pos_embed(v, want)
            changed.append(k)
        elif k.endswith(("rel_pos_h", "rel_pos_w")) and v.dim() == 2 and len(want) == 2 and want[1] == v.shape[1]:
            out[k] = _resize_rel_pos(v, want)
            changed.append(k)
        else:
            raise CheckpointError(f"tensor {k} has shape {tuple(v.shape)} but the model expects {want}: only "
                                  "position embeddings change with the input size, so this is another architecture")
    return out, changed


def at_input_size(model, image_size: int):
    """The same SAM (weights, prompt encoder, decoder) run at another input side: a new SamModel whose config says
    `image_size` and whose grid tensors are interpolated (`resize_grid_tensors`). `model` is not modified.

    Args:
        model: a transformers SamModel built by this project (`backend.models.registry.build_model` or a loader).
        image_size: the new padded input side in pixels; a multiple of the patch size, at least 4 patches.

    Returns:
        The new SamModel in eval mode (`repsam_spec` and `repsam_pretrained` carried over), or `model` itself when
        it already runs at `image_size`.
    """
    import copy
    import dataclasses

    from transformers import SamModel

    vc = model.config.vision_config
    patch = int(vc.patch_size)
    if not isinstance(image_size, int) or image_size % patch or image_size < 4 * patch:
        raise CheckpointError(f"input size {image_size!r} px: it must be a multiple of the patch size ({patch} px) "
                              f"and at least {4 * patch} px")
    if int(vc.image_size) == image_size:
        return model
    if hasattr(model, "tinyvit_shape"):
        raise CheckpointError(f"MobileSAM runs at its own {int(vc.image_size)} px input only (its TinyViT's stage "
                              f"grids are fixed by it); {image_size} px is not supported")
    config = copy.deepcopy(model.config)
    config.vision_config.image_size = image_size
    pc = config.prompt_encoder_config
    pc.image_size = image_size
    pc.image_embedding_size = image_size // int(pc.patch_size)  # derived once in the config's __init__
    out = SamModel(config)
    spec = getattr(model, "repsam_spec", None)
    if spec is not None and getattr(spec, "conv_stem", False):
        from backend.models.registry import ConvStem

        out.vision_encoder.patch_embed.projection = ConvStem(spec.hidden, spec.patch)
    state, _ = resize_grid_tensors(model.state_dict(), out.state_dict())
    out.load_state_dict(state, strict=True)
    out.shared_image_embedding.positional_embedding.requires_grad_(False)
    if spec is not None:
        out.repsam_spec = dataclasses.replace(spec, image_size=image_size)  # type: ignore[attr-defined]
    if hasattr(model, "repsam_pretrained"):
        out.repsam_pretrained = model.repsam_pretrained  # type: ignore[attr-defined]
    return out.to(next(model.parameters()).device).eval()

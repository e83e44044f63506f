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

__all__ = ["resize_grid_tensors"]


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

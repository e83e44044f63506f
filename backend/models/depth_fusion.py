"""Gated depth fusion on SAM's image embedding (docs/design.md):

    F_fused = W_f [F_rgb; F_d] + g ⊙ F_d,    g = σ(MLP([F_rgb; F_d]))

F_d comes from a ResNet-18-shaped depth encoder (input: normalised depth in metres + a validity channel),
with its stride-8/16/32 stages projected to the embedding's C x h x w and summed. GroupNorm replaces BatchNorm
(fine-tuning batches are a few images). No ImageNet weights exist here: it trains from scratch unless a local
checkpoint is given. At initialisation W_f = [I; 0] and the gate bias is negative, so the fused embedding
starts close to F_rgb and adding fusion does not wreck a pretrained model.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import load_file
from torch import nn

from backend.errors import CheckpointError
from backend.models.depth_config import DepthConfig
from backend.models.preprocess import prepare_depth

__all__ = ["depth_input", "normalise_depth", "DepthEncoder", "DepthFusion", "load_depth_weights"]


def depth_input(depth: np.ndarray, image_size: int) -> torch.Tensor:
    """Depth in metres -> float32[1, S, S] in the padded model-input frame (longest side resized to `image_size`
    by nearest neighbour, so holes stay 0; padding 0 = missing). Same as `backend.models.preprocess.prepare_depth`,
    which the predictor uses, so training and inference see identical depth."""
    return prepare_depth(np.asarray(depth, np.float32), image_size)[0]


def normalise_depth(depth: torch.Tensor, *, min_std_m: float = 0.05) -> torch.Tensor:
    """float[B, 1, S, S] metres (0 = missing) -> float[B, 2, S, S]: channel 0 = (depth - mean) / max(std,
    min_std_m) over each image's valid pixels (0 where missing), channel 1 = validity (1 = measured)."""
    valid = (depth > 0).to(depth.dtype)
    n = valid.sum(dim=(1, 2, 3), keepdim=True).clamp(min=1)
    mean = (depth * valid).sum(dim=(1, 2, 3), keepdim=True) / n
    var = (((depth - mean) * valid) ** 2).sum(dim=(1, 2, 3), keepdim=True) / n
    z = (depth - mean) / var.sqrt().clamp(min=min_std_m) * valid
    return torch.cat([z, valid], 1)


def _gn(c: int) -> nn.GroupNorm:
    return nn.GroupNorm(min(8, c), c)


class _BasicBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.n1 = _gn(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.n2 = _gn(cout)
        self.down = None if stride == 1 and cin == cout else nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), _gn(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.n1(self.conv1(x)))
        y = self.n2(self.conv2(y))
        return F.relu(y + (x if self.down is None else self.down(x)))


class DepthEncoder(nn.Module):
    """ResNet-18 topology (7x7 stem, max-pool, 4 stages x 2 basic blocks, widths w, 2w, 4w, 8w) on 2 channels.

    Input float[B, 2, S, S] (`normalise_depth`); output F_d float[B, C, h, w] (stride-8/16/32 stages projected
    by 1x1 convs, resized to h x w, summed, then GroupNorm(1, C) so F_d has unit scale like SAM's neck output).
    """

    def __init__(self, embed_dim: int, *, width: int = 64, in_channels: int = 2) -> None:
        super().__init__()
        w = width
        self.stem = nn.Sequential(nn.Conv2d(in_channels, w, 7, 2, 3, bias=False), _gn(w), nn.ReLU(), nn.MaxPool2d(3, 2, 1))
        chans = [w, 2 * w, 4 * w, 8 * w]
        stages, cin = [], w
        for i, c in enumerate(chans):
            stages.append(nn.Sequential(_BasicBlock(cin, c, 1 if i == 0 else 2), _BasicBlock(c, c, 1)))
            cin = c
        self.stages = nn.ModuleList(stages)
        self.proj = nn.ModuleList([nn.Conv2d(c, embed_dim, 1) for c in chans[1:]])
        self.norm = nn.GroupNorm(1, embed_dim)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
        x = self.stem(x)
        feats = []
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        out = 0
        for p, f in zip(self.proj, feats[1:]):
            out = out + F.interpolate(p(f), size=size, mode="bilinear", align_corners=False)
        return self.norm(out)


class DepthFusion(nn.Module):
    """F_fused = W_f[F_rgb; F_d] + σ(MLP([F_rgb; F_d])) ⊙ F_d, applied to SAM's image embedding.

    Args:
        embed_dim: C of the image embedding.
        width: base width of the depth encoder (64 = ResNet-18).
        gate_hidden: hidden channels of the gate MLP (1x1 convs).
        gate_bias: initial bias of the gate's last layer (negative: the gate starts nearly closed).
        min_std_m: floor of the per-image depth std used to normalise depth, metres.
    """

    def __init__(self, embed_dim: int, *, width: int = 64, gate_hidden: int = 32, gate_bias: float = -4.0,
                 min_std_m: float = 0.05) -> None:
        super().__init__()
        self.min_std_m = float(min_std_m)
        C = embed_dim
        self.encoder = DepthEncoder(C, width=width)
        self.w_f = nn.Conv2d(2 * C, C, 1)
        with torch.no_grad():  # W_f = [I; 0]: the fused embedding starts as F_rgb
            self.w_f.weight.zero_()
            self.w_f.weight[:, :C, 0, 0] = torch.eye(C)
            self.w_f.bias.zero_()
        self.gate = nn.Sequential(nn.Conv2d(2 * C, gate_hidden, 1), nn.GELU(), nn.Conv2d(gate_hidden, C, 1))
        with torch.no_grad():
            self.gate[-1].weight.mul_(0.1)
            self.gate[-1].bias.fill_(gate_bias)

    @classmethod
    def from_config(cls, embed_dim: int, cfg: DepthConfig) -> "DepthFusion":
        """The fusion module `cfg` describes, on an image embedding of `embed_dim` channels (weights fresh)."""
        return cls(embed_dim, width=cfg.width, gate_hidden=cfg.gate_hidden, gate_bias=cfg.gate_bias,
                   min_std_m=cfg.min_std_m)

    def forward(self, f_rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """f_rgb float[B, C, h, w] image embedding; depth float[B, 1, S, S] metres, 0 = missing (`depth_input`,
        i.e. the predictor's `prepare_depth`) -> fused embedding float[B, C, h, w]."""
        x_d = normalise_depth(depth.to(f_rgb.dtype), min_std_m=self.min_std_m)
        f_d = self.encoder(x_d, tuple(f_rgb.shape[-2:]))
        x = torch.cat([f_rgb, f_d], 1)
        return self.w_f(x) + torch.sigmoid(self.gate(x)) * f_d

    def fuse(self, embeddings: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """The predictor's depth-fusion hook (backend.models.handle.FusionTransform): same as forward."""
        return self(embeddings, depth)


def load_depth_weights(module: nn.Module, path: str | Path, *, encoder_only: bool = False) -> None:
    """Load a local safetensors checkpoint into a `DepthFusion` (or only its depth encoder).

    Keys are those of `DepthFusion.state_dict()` (or `DepthEncoder.state_dict()`, optionally prefixed
    `encoder.`). `CheckpointError` naming the file and the mismatch otherwise.
    """
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"depth checkpoint {path} does not exist: give a local safetensors file or leave "
                              "DepthConfig.checkpoint empty to train the depth encoder from scratch")
    try:
        state = load_file(str(path))
    except Exception as e:
        raise CheckpointError(f"{path} is not a readable safetensors file ({e})") from e
    target = module.encoder if encoder_only else module
    if encoder_only:
        state = {k.removeprefix("encoder."): v for k, v in state.items()}
    try:
        target.load_state_dict(state, strict=True)
    except RuntimeError as e:
        raise CheckpointError(f"{path} does not fit this depth fusion module ({str(e)[:300]}); check "
                              "DepthConfig.width and the model's embedding size") from e

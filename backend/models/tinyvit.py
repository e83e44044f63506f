"""MobileSAM's image encoder: a TinyViT (Wu et al., ECCV 2022) modified by Zhang et al. (2023) to give SAM's image
embedding (d_model channels on a 64 x 64 grid at 1024 px).

TinyViT is a conv stem (two stride-2 3x3 convolutions, /4), a stage of MBConv blocks, then three stages of
attention blocks with a patch-merging step (1x1 conv, stride-s depthwise 3x3, 1x1 conv) in front of each. MobileSAM
changes two things: the last patch merging keeps the grid (stride 1, so the encoder's stride is 16, as SAM's ViT),
and SAM's neck (1x1 conv, LayerNorm2d, 3x3 conv, LayerNorm2d) replaces the classifier. timm's TinyViT has neither
change, so the encoder is written here (checked against MobileSAM's own code: tests/backend/models/test_mobile_sam.py).

Differences from the reference code that leave the maths unchanged:
- every Conv2d + BatchNorm2d pair is one Conv2d with a bias (the BatchNorm folded in when a checkpoint is converted,
  `backend.models.mobile_sam_convert`): eval-mode BatchNorm is an affine map per channel, and a training loop's
  train mode then cannot update running statistics the checkpoint fixed;
- the attention blocks are one flat list (`backbone.blocks.N`, as SAM 2's Hiera blocks) beside the conv stage
  (`backbone.conv_blocks`) and the patch mergings (`backbone.merges`), so the project's LoRA targets
  (`backend.models.targets`) and the CKA taps find the attention blocks by the same module path.

An attention block attends within windows (zero-padded to whole windows, without masking, as the reference does),
adds a learned bias per head and per (|dy|, |dx|) offset inside the window, then a depthwise 3x3 conv and an MLP.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn
from transformers import SamVisionConfig
from transformers.models.sam.modeling_sam import SamVisionEncoderOutput, SamVisionNeck

__all__ = ["TinyVitShape", "TinyVitEncoder", "TinyVitBackbone", "TinyVitBlock", "MBConv", "PatchMerging"]


@dataclass(frozen=True)
class TinyVitShape:
    """The sizes of a MobileSAM image encoder.

    Args:
        dims: width of each of the 4 stages (stage 0 is MBConv, stages 1-3 attention).
        depths: blocks per stage.
        heads: attention heads of stages 1-3 (stage 0 has none).
        windows: attention window side (tokens) of stages 1-3.
        strides: stride of the patch merging in front of stages 1-3 (MobileSAM: 2, 2, 1).
        d_model: the neck's output channels (the image embedding's; the mask decoder's width).
        image_size: square input side, pixels.
        mlp_ratio: MLP width / block width in the attention blocks; expand: MBConv's expansion.
    """

    dims: tuple[int, int, int, int] = (64, 128, 160, 320)
    depths: tuple[int, int, int, int] = (2, 2, 6, 2)
    heads: tuple[int, int, int] = (4, 5, 10)
    windows: tuple[int, int, int] = (7, 14, 7)
    strides: tuple[int, int, int] = (2, 2, 1)
    d_model: int = 256
    image_size: int = 1024
    mlp_ratio: float = 4.0
    expand: float = 4.0

    def __post_init__(self) -> None:
        if len(self.dims) != 4 or len(self.depths) != 4 or min(self.depths) < 1:
            raise ValueError(f"TinyVitShape: dims and depths must have 4 stages (depths >= 1), got {self.dims}, "
                             f"{self.depths}")
        if len(self.heads) != 3 or len(self.windows) != 3 or len(self.strides) != 3:
            raise ValueError("TinyVitShape: heads, windows and strides must have one entry per attention stage (3)")
        if any(d % h for d, h in zip(self.dims[1:], self.heads)):
            raise ValueError(f"TinyVitShape: each attention stage's width {self.dims[1:]} must be a multiple of its "
                             f"heads {self.heads}")
        if self.image_size % self.patch:
            raise ValueError(f"TinyVitShape: image_size {self.image_size} must be a multiple of the encoder's "
                             f"stride {self.patch}")

    @property
    def patch(self) -> int:
        """Input pixels per image-embedding token (the stem's 4 times the mergings' strides)."""
        return 4 * math.prod(self.strides)

    @property
    def grids(self) -> tuple[int, int, int, int]:
        """Token-grid side of each stage."""
        g = [self.image_size // 4]
        for s in self.strides:
            g.append(g[-1] // s)
        return tuple(g)  # type: ignore[return-value]

    def block_shapes(self) -> list[tuple[int, int, int]]:
        """(width, grid side, stage) of every attention block (`backbone.blocks`), in order."""
        return [(self.dims[s], self.grids[s], s) for s in (1, 2, 3) for _ in range(self.depths[s])]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _dw(ch: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(ch, ch, 3, stride, 1, groups=ch)


class MBConv(nn.Module):
    """Inverted residual: 1x1 expand, GELU, depthwise 3x3, GELU, 1x1 project, + input, GELU.
    float[B, C, H, W] -> float[B, C, H, W]."""

    def __init__(self, dim: int, expand: float) -> None:
        super().__init__()
        hidden = int(dim * expand)
        self.conv1, self.conv2, self.conv3 = nn.Conv2d(dim, hidden, 1), _dw(hidden), nn.Conv2d(hidden, dim, 1)
        self.act = nn.GELU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.conv3(self.act(self.conv2(self.act(self.conv1(x)))))
        return self.act(x + y)


class PatchMerging(nn.Module):
    """1x1 conv to the next width, GELU, depthwise 3x3 with `stride`, GELU, 1x1 conv.
    float[B, C, H, W] or tokens float[B, H*W, C] on a `grid` x `grid` grid -> tokens float[B, H'*W', C']."""

    def __init__(self, dim: int, out: int, stride: int, grid: int) -> None:
        super().__init__()
        self.grid = grid
        self.conv1, self.conv2, self.conv3 = nn.Conv2d(dim, out, 1), _dw(out, stride), nn.Conv2d(out, out, 1)
        self.act = nn.GELU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() == 3:
            x = x.view(x.shape[0], self.grid, self.grid, -1).permute(0, 3, 1, 2)
        x = self.conv3(self.act(self.conv2(self.act(self.conv1(x)))))
        return x.flatten(2).transpose(1, 2)


class TinyVitAttention(nn.Module):
    """Multi-head self-attention over the tokens of one window with a learned bias per head and window offset.

    float[B', w*w, C] -> float[B', w*w, C]. `qkv` is one Linear C -> 3C whose output is per head [q | k | v]
    (as the reference's, so its weights load as they are); `proj` is C -> C."""

    def __init__(self, dim: int, heads: int, window: int) -> None:
        super().__init__()
        self.heads, self.head_dim = heads, dim // heads
        self.norm = nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        points = list(itertools.product(range(window), range(window)))
        offsets: dict[tuple[int, int], int] = {}
        idx = [offsets.setdefault((abs(a[0] - b[0]), abs(a[1] - b[1])), len(offsets)) for a in points for b in points]
        self.attention_biases = nn.Parameter(torch.zeros(heads, len(offsets)))
        self.register_buffer("bias_index", torch.tensor(idx).view(len(points), len(points)), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, _ = x.shape
        q, k, v = self.qkv(self.norm(x)).view(b, n, self.heads, 3 * self.head_dim).transpose(1, 2).chunk(3, dim=-1)
        bias = self.attention_biases[:, self.bias_index].to(q.dtype)
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=bias)
        return self.proj(out.transpose(1, 2).reshape(b, n, -1))


class TinyVitMlp(nn.Module):
    """LayerNorm, Linear C -> rC, GELU, Linear rC -> C (float[..., C] -> float[..., C])."""

    def __init__(self, dim: int, ratio: float) -> None:
        super().__init__()
        self.norm, self.fc1, self.fc2, self.act = nn.LayerNorm(dim), nn.Linear(dim, int(dim * ratio)), \
            nn.Linear(int(dim * ratio), dim), nn.GELU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(self.norm(x))))


class TinyVitBlock(nn.Module):
    """Windowed attention (+ residual), depthwise 3x3 conv, MLP (+ residual) on a `grid` x `grid` token grid.
    Tokens float[B, grid*grid, C] -> float[B, grid*grid, C]."""

    def __init__(self, dim: int, heads: int, window: int, grid: int, mlp_ratio: float) -> None:
        super().__init__()
        self.grid, self.window = grid, window
        self.attn = TinyVitAttention(dim, heads, window)
        self.local_conv = _dw(dim)
        self.mlp = TinyVitMlp(dim, mlp_ratio)

    def _windowed(self, x: torch.Tensor) -> torch.Tensor:
        b, n, c = x.shape
        g, w = self.grid, self.window
        pad = (w - g % w) % w
        x = F.pad(x.view(b, g, g, c), (0, 0, 0, pad, 0, pad))  # zeros, attended without a mask (as the reference)
        nw = (g + pad) // w
        x = x.view(b, nw, w, nw, w, c).transpose(2, 3).reshape(b * nw * nw, w * w, c)
        x = self.attn(x).view(b, nw, nw, w, w, c).transpose(2, 3).reshape(b, g + pad, g + pad, c)
        return x[:, :g, :g].reshape(b, n, c)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, c = x.shape
        x = x + self._windowed(x)
        x = self.local_conv(x.transpose(1, 2).reshape(b, c, self.grid, self.grid)).view(b, c, n).transpose(1, 2)
        return x + self.mlp(x)


class TinyVitStem(nn.Module):
    """Two stride-2 3x3 convs (3 -> C/2 -> C) with a GELU between: float[B, 3, S, S] -> float[B, C, S/4, S/4]."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.conv1, self.act, self.conv2 = nn.Conv2d(3, dim // 2, 3, 2, 1), nn.GELU(), nn.Conv2d(dim // 2, dim, 3, 2, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv2(self.act(self.conv1(x)))


class TinyVitBackbone(nn.Module):
    """The TinyViT trunk: stem, MBConv stage, then (merge, attention stage) x 3.
    float[B, 3, S, S] -> float[B, g, g, dims[3]] (channels last, g = S / patch)."""

    def __init__(self, shape: TinyVitShape) -> None:
        super().__init__()
        self.shape = shape
        d, grids = shape.dims, shape.grids
        self.patch_embed = TinyVitStem(d[0])
        self.conv_blocks = nn.ModuleList(MBConv(d[0], shape.expand) for _ in range(shape.depths[0]))
        self.merges = nn.ModuleList(PatchMerging(d[s], d[s + 1], shape.strides[s], grids[s]) for s in range(3))
        self.blocks = nn.ModuleList(
            TinyVitBlock(d[s], shape.heads[s - 1], shape.windows[s - 1], grids[s], shape.mlp_ratio)
            for s in (1, 2, 3) for _ in range(shape.depths[s]))

    def forward(self, pixel_values: torch.Tensor) -> torch.Tensor:
        x = self.patch_embed(pixel_values)
        for blk in self.conv_blocks:
            x = blk(x)
        i = 0
        for s in (1, 2, 3):
            x = self.merges[s - 1](x)
            for blk in self.blocks[i:i + self.shape.depths[s]]:
                x = blk(x)
            i += self.shape.depths[s]
        g = self.shape.grids[3]
        return x.view(x.shape[0], g, g, -1)


class TinyVitEncoder(nn.Module):
    """MobileSAM's image encoder in the place of SamModel's `vision_encoder`: the TinyViT trunk and SAM's neck.

    `forward(pixel_values float[B, 3, S, S])` returns a `SamVisionEncoderOutput` whose `last_hidden_state` (also
    `[0]`) is the image embedding float[B, d_model, g, g]."""

    def __init__(self, shape: TinyVitShape) -> None:
        super().__init__()
        self.tinyvit_shape = shape
        self.backbone = TinyVitBackbone(shape)
        self.neck = SamVisionNeck(SamVisionConfig(hidden_size=shape.dims[3], output_channels=shape.d_model))
        self.reset_parameters()

    @property
    def input_size(self) -> int:
        return int(self.tinyvit_shape.image_size)

    def block_shapes(self) -> list[tuple[int, int, int]]:
        """(width, grid side, stage) of each attention block, in order."""
        return self.tinyvit_shape.block_shapes()

    def get_input_embeddings(self) -> nn.Module:
        return self.backbone.patch_embed

    @torch.no_grad()
    def reset_parameters(self) -> None:
        """Random init as TinyViT's: Linear ~ truncated N(0, 0.02) with zero bias, LayerNorm 1 / 0, window biases
        0; convolutions keep PyTorch's default."""
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.trunc_normal_(m.weight, std=0.02)
                nn.init.zeros_(m.bias)
            elif isinstance(m, nn.LayerNorm):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
            elif isinstance(m, TinyVitAttention):
                nn.init.zeros_(m.attention_biases)

    def forward(self, pixel_values: torch.Tensor, **_: Any) -> SamVisionEncoderOutput:
        return SamVisionEncoderOutput(last_hidden_state=self.neck(self.backbone(pixel_values)))

"""The modules of Chen et al.'s SAM-Adapter (2023, arXiv 2304.09148; its code derives from EVP, Liu et al. 2023,
"Explicit Visual Prompting"): task-specific prompts added to the input of every block of a frozen encoder.

Per image, two features of width d = dim // scale:
    embedding feature   F_pe = Linear(dim -> d)(patch embedding)            (their "embedding tune")
    handcrafted feature F_hfc = PatchConv(3 -> d)(high_pass(image))        (their FFT high-frequency component)
and per block i the prompt P_i = Up(GELU(Linear_i(F_pe + F_hfc))), with one Up(d -> dim) shared by every block,
added to the block's input tokens. Like theirs, nothing is zero-initialised (Linear: truncated normal, std 0.02;
conv: normal, std sqrt(2 / fan_out)), so the adapted model differs from the base at step 0.

The modules live in `model.sam_adapter_prompts` and act through hooks (a forward hook on
`vision_encoder.patch_embed` computes the prompts from its input pixels and output, a pre-hook on each
`vision_encoder.layers[i]` adds P_i), so the base weights keep their names.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from backend.errors import CheckpointError, ConfigError, ModelError

__all__ = ["FREQ_RATE", "high_pass", "SAMAdapterPrompts", "sam_adapter_chen_params", "insert_sam_adapter_prompts"]

FREQ_RATE = 0.25  # their `freq_nums`: the removed low-frequency square covers this fraction of the spectrum


def high_pass(images: torch.Tensor, rate: float = FREQ_RATE) -> torch.Tensor:
    """The high-frequency component of images: float[B, C, H, W] -> float32[B, C, H, W] (>= 0).

    The centred 2-D spectrum (FFT, "forward" norm) loses a central square of side 2 * floor(sqrt(H * W * rate) / 2)
    around the DC term; the inverse FFT's real part, absolute value, is returned. A constant image gives zeros.
    """
    x = images.float()
    h, w = x.shape[-2:]
    half = int(math.sqrt(h * w * rate) // 2)
    spec = torch.fft.fftshift(torch.fft.fft2(x, norm="forward"), dim=(-2, -1))
    keep = torch.ones((h, w), device=x.device)
    keep[h // 2 - half: h // 2 + half, w // 2 - half: w // 2 + half] = 0.0
    spec = torch.fft.ifftshift(spec * keep, dim=(-2, -1))
    return torch.fft.ifft2(spec, norm="forward").real.abs()


def sam_adapter_chen_params(dim: int, blocks: int, patch: int, scale: int) -> int:
    """Exact trainable parameters of the prompts on an encoder of width `dim`, `blocks` blocks and `patch` px
    patches, d = dim // scale: 2*dim*d + dim + 2*d + 3*patch²*d + blocks*(d² + d)."""
    d = dim // scale
    return (dim * d + d) + (3 * patch * patch * d + d) + blocks * (d * d + d) + (d * dim + dim)


class SAMAdapterPrompts(nn.Module):
    """The prompt generator of one encoder.

    Args:
        dim: encoder width (tokens' channels). blocks: encoder depth. patch: patch size in pixels (the handcrafted
        feature's conv has kernel = stride = patch, so its grid is the patch embedding's). scale: d = dim // scale.
    """

    def __init__(self, dim: int, blocks: int, patch: int, scale: int) -> None:
        super().__init__()
        d = dim // scale
        if d < 1:
            raise ConfigError(f"AdapterConfig.sam_adapter_scale={scale} leaves no width on this encoder (width {dim}):"
                              f" use a scale <= {dim}")
        self.width = d
        self.embedding_tune = nn.Linear(dim, d)
        self.handcrafted = nn.Conv2d(3, d, kernel_size=patch, stride=patch)
        self.block_mlps = nn.ModuleList([nn.Sequential(nn.Linear(d, d), nn.GELU()) for _ in range(blocks)])
        self.shared_up = nn.Linear(d, dim)
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.trunc_normal_(m.weight, std=0.02)
                nn.init.zeros_(m.bias)
            elif isinstance(m, nn.Conv2d):
                nn.init.normal_(m.weight, 0.0, math.sqrt(2.0 / (patch * patch * d)))
                nn.init.zeros_(m.bias)
        self.current: list[torch.Tensor] | None = None  # the prompts of the image being encoded

    def features(self, pixels: torch.Tensor, patch_embedding: torch.Tensor) -> torch.Tensor:
        """F_pe + F_hfc: pixels float[B, 3, H, W] (the encoder's normalised input), patch_embedding float[B, h, w,
        dim] (before the positional embedding) -> float[B, h, w, d]."""
        hfc = self.handcrafted(high_pass(pixels).to(self.handcrafted.weight.dtype)).permute(0, 2, 3, 1)
        if hfc.shape[1:3] != patch_embedding.shape[1:3]:
            raise ModelError(f"SAM-Adapter: the high-frequency grid {tuple(hfc.shape[1:3])} is not the patch grid "
                             f"{tuple(patch_embedding.shape[1:3])}; the input size must be a multiple of the patch")
        return self.embedding_tune(patch_embedding) + hfc

    def forward(self, pixels: torch.Tensor, patch_embedding: torch.Tensor) -> list[torch.Tensor]:
        """The per-block prompts P_i, each float[B, h, w, dim] (added to block i's input tokens)."""
        f = self.features(pixels, patch_embedding)
        return [self.shared_up(mlp(f)) for mlp in self.block_mlps]


def insert_sam_adapter_prompts(model: nn.Module, scale: int) -> SAMAdapterPrompts:
    """Add the SAM-Adapter prompt generator to a SamModel (in place, as `model.sam_adapter_prompts`) and hook it
    into its vision encoder; returns it."""
    if hasattr(model, "sam_adapter_prompts"):
        raise ModelError("this model already has SAM-Adapter prompts; build a fresh base model first")
    enc = model.vision_encoder
    vc = model.config.vision_config
    ref = enc.layers[0].attn.proj.weight
    gen = SAMAdapterPrompts(int(vc.hidden_size), len(enc.layers), int(vc.patch_size), scale)
    gen.to(device=ref.device, dtype=ref.dtype)
    model.sam_adapter_prompts = gen

    def make_prompts(_m: nn.Module, args: tuple, out: torch.Tensor) -> None:
        gen.current = gen(args[0], out)

    def add_prompt(i: int):
        def pre(_m: nn.Module, args: tuple, kwargs: dict):
            if gen.current is None:
                raise ModelError("SAM-Adapter: a block ran before the patch embedding (call the vision encoder)")
            if args:
                return (args[0] + gen.current[i].to(args[0].dtype), *args[1:]), kwargs
            return args, {**kwargs, "hidden_states": kwargs["hidden_states"] + gen.current[i]}
        return pre

    enc.patch_embed.register_forward_hook(make_prompts)
    for i, layer in enumerate(enc.layers):
        layer.register_forward_pre_hook(add_prompt(i), with_kwargs=True)
    enc.layers[-1].register_forward_hook(lambda *_: setattr(gen, "current", None))  # do not keep the graph
    return gen


def load_prompts_state(model: nn.Module, state: dict[str, torch.Tensor]) -> None:
    """Load weights saved from `model.sam_adapter_prompts.state_dict()` (strict; `CheckpointError` naming the
    mismatch)."""
    try:
        model.sam_adapter_prompts.load_state_dict(state, strict=True)
    except (RuntimeError, AttributeError) as e:
        raise CheckpointError(f"the SAM-Adapter weights do not fit this model ({e}); check the run's model and "
                              "sam_adapter_scale") from e

"""Registry of SAM builders: the embedded `sam-tiny`, the real SAM sizes (ViT-B/L/H), HQ-SAM on each of them,
SAM 2's Hiera sizes (tiny/small/base-plus/large, plus `sam2-toy`, a random-weight size for tests) and MobileSAM
(`mobile-sam`, its TinyViT-5M, plus `mobile-sam-toy` for tests).

Every builder returns a transformers `SamModel` whose module names are those of Meta's SAM
(`vision_encoder.layers.N.attn.qkv`, `.attn.proj`, `mask_decoder.*`), so PEFT and the layer-wise analysis work
the same on every size. Variant hyperparameters live only here.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from transformers import SamConfig, SamMaskDecoderConfig, SamModel, SamPromptEncoderConfig, SamVisionConfig

from backend.errors import ModelError
from backend.models.hq_model import HQSamModel, hq_config
from backend.models.mobile_sam import MobileSamModel, mobile_sam_config
from backend.models.refine import GuidedRefineConfig
from backend.models.sam2_model import SAM2_PATCH, Sam2ImageModel, Sam2Shape, sam2_config
from backend.models.tinyvit import TinyVitShape

__all__ = ["ModelSpec", "MODELS", "model_spec", "sam_config", "build_model", "ConvStem", "INIT_STD", "FOURIER_SCALE"]

INIT_STD = 0.02  # SamVisionConfig.initializer_range defaults to 1e-10, which leaves a random model dead.
# Meta's SAM draws the prompt encoder's random Fourier matrix with scale 1 and keeps it fixed (a buffer);
# transformers draws it with std = hidden_size / 2 (64 for sam-tiny, 384 for ViT-B) as a trainable parameter.
# Loaded checkpoints overwrite it, but a randomly initialised model then encodes every point and box as
# ~100 cycles across the image, a positional hash the decoder cannot learn to localise with.
FOURIER_SCALE = 1.0
FAMILIES = ("sam", "sam-hq", "sam2", "mobile-sam")


@dataclass(frozen=True)
class ModelSpec:
    """One registered architecture.

    Args:
        name: registry name (`sam-tiny`, `sam-vit-b`, ...).
        hidden: encoder width; blocks: encoder depth; heads: attention heads; global_attn: global-attention blocks.
        image_size: square input side in pixels (longest side is resized to it, then padded).
        patch: patch size in pixels; out_channels: image-embedding channels.
        window: windowed-attention size in tokens; conv_stem: a 3-conv stem replaces the single patch conv.
        decoder_mlp: mask-decoder MLP width; description: one line for `list_models()`.
        mask_refine: the edge-aware upscale its masks get by default (`backend.models.refine`), or None for
            SAM's bilinear upscale. Set where it was measured to help: sam-tiny, whose 192 px mask grid covers 3.3
            frame pixels a logit at 640x480.
        family: `sam` (transformers `SamModel`) or `sam-hq` (HQ-SAM: `backend.models.hq_sam.HQSamModel`, SAM's
            ViT with the HQ mask decoder) or `sam2` (SAM 2: `backend.models.sam2_model.Sam2ImageModel`; the ViT fields
            then describe its Hiera's first stage, and `sam2` holds all its sizes) or `mobile-sam` (MobileSAM:
            `backend.models.mobile_sam.MobileSamModel`, a TinyViT encoder with SAM's prompt encoder and decoder; the
            ViT fields then describe its first attention stage and its attention blocks, `tinyvit` holds all sizes).
        sam2: the sizes of a SAM 2 model (family `sam2` only).
        tinyvit: the encoder sizes of a MobileSAM (family `mobile-sam` only).
    """

    name: str
    hidden: int
    blocks: int
    heads: int
    global_attn: tuple[int, ...]
    image_size: int
    patch: int
    out_channels: int
    window: int
    conv_stem: bool
    decoder_mlp: int
    description: str
    mask_refine: GuidedRefineConfig | None = None
    family: str = "sam"
    sam2: Sam2Shape | None = None
    tinyvit: TinyVitShape | None = None

    def __post_init__(self) -> None:
        if self.family not in FAMILIES:
            raise ValueError(f"ModelSpec.family must be one of {FAMILIES}, got {self.family!r}")
        if (self.family == "sam2") != (self.sam2 is not None):
            raise ValueError("ModelSpec.sam2 (the SAM 2 sizes) is required for family 'sam2' and only for it")
        if (self.family == "mobile-sam") != (self.tinyvit is not None):
            raise ValueError("ModelSpec.tinyvit (the TinyViT sizes) is required for family 'mobile-sam' and only for it")

    @property
    def grid(self) -> int:
        """Side of the image-embedding grid, in tokens."""
        return self.image_size // self.patch


MODELS: dict[str, ModelSpec] = {
    "sam-tiny": ModelSpec(
        "sam-tiny", hidden=128, blocks=12, heads=4, global_attn=(2, 5, 8, 11), image_size=384, patch=8,
        out_channels=128, window=8, conv_stem=True, decoder_mlp=512,
        description="SAM architecture at laptop size (12 blocks, width 128, 384 px), pretrained by this project "
        "on the synthetic natural domain; weights ship in the repo",
        mask_refine=GuidedRefineConfig(),
    ),
    "sam-vit-b": ModelSpec(
        "sam-vit-b", hidden=768, blocks=12, heads=12, global_attn=(2, 5, 8, 11), image_size=1024, patch=16,
        out_channels=256, window=14, conv_stem=False, decoder_mlp=2048,
        description="Meta SAM ViT-B (91M encoder parameters); load weights from a local checkpoint",
    ),
    "sam-vit-l": ModelSpec(
        "sam-vit-l", hidden=1024, blocks=24, heads=16, global_attn=(5, 11, 17, 23), image_size=1024, patch=16,
        out_channels=256, window=14, conv_stem=False, decoder_mlp=2048,
        description="Meta SAM ViT-L (308M encoder parameters); load weights from a local checkpoint",
    ),
    "sam-vit-h": ModelSpec(
        "sam-vit-h", hidden=1280, blocks=32, heads=16, global_attn=(7, 15, 23, 31), image_size=1024, patch=16,
        out_channels=256, window=14, conv_stem=False, decoder_mlp=2048,
        description="Meta SAM ViT-H (637M encoder parameters); load weights from a local checkpoint",
    ),
}
for _size, _params in (("b", "91M"), ("l", "308M"), ("h", "637M")):
    _sam = MODELS[f"sam-vit-{_size}"]
    MODELS[f"sam-hq-vit-{_size}"] = ModelSpec(
        f"sam-hq-vit-{_size}", hidden=_sam.hidden, blocks=_sam.blocks, heads=_sam.heads, global_attn=_sam.global_attn,
        image_size=_sam.image_size, patch=_sam.patch, out_channels=_sam.out_channels, window=_sam.window,
        conv_stem=False, decoder_mlp=_sam.decoder_mlp, family="sam-hq",
        description=f"HQ-SAM ViT-{_size.upper()} (SAM's {_params} encoder + HQ mask decoder); weights cannot be "
        f"downloaded here: start with --model /path/to/sam_hq_vit_{_size}.pth",
    )


def sam2_spec(name: str, shape: Sam2Shape, description: str) -> ModelSpec:
    """The ModelSpec of a SAM 2 shape (its ViT-style fields describe Hiera's first stage)."""
    return ModelSpec(name, hidden=shape.embed_dim, blocks=sum(shape.stages), heads=shape.heads,
                     global_attn=shape.global_attn, image_size=shape.image_size, patch=SAM2_PATCH,
                     out_channels=shape.d_model, window=shape.window[0], conv_stem=False, decoder_mlp=2048,
                     description=description, family="sam2", sam2=shape)


SAM2_SHAPES: dict[str, tuple[Sam2Shape, str]] = {  # Meta's sam2.1_hiera_*.yaml (SAM 2 and 2.1 share the shapes)
    "sam2-hiera-tiny": (Sam2Shape(96, 1, (1, 2, 7, 2), (5, 7, 9)), "27M"),
    "sam2-hiera-small": (Sam2Shape(96, 1, (1, 2, 11, 2), (7, 10, 13)), "34M"),
    "sam2-hiera-base-plus": (Sam2Shape(112, 2, (2, 3, 16, 3), (12, 16, 20), bkg=(14, 14)), "69M"),
    "sam2-hiera-large": (Sam2Shape(144, 2, (2, 6, 36, 4), (23, 33, 43), window=(8, 4, 16, 8)), "213M"),
}
for _name, (_shape, _params) in SAM2_SHAPES.items():
    _file = _name.replace("sam2-", "sam2.1_").replace("-", "_")
    MODELS[_name] = sam2_spec(_name, _shape, f"Meta SAM 2 / 2.1 Hiera-{_name.split('-')[-1]} ({_params} encoder parameters); "
                              f"weights cannot be downloaded here: start with --model /path/to/{_file}.pt")
MODELS["sam2-toy"] = sam2_spec(
    "sam2-toy", Sam2Shape(16, 1, (1, 1, 2, 1), (3,), d_model=32, image_size=256),
    "SAM 2 architecture at test size (Hiera 16-128 wide, 5 blocks, 256 px); random weights only (tests, benchmarks)")


def mobile_sam_spec(name: str, shape: TinyVitShape, decoder_mlp: int, description: str) -> ModelSpec:
    """The ModelSpec of a MobileSAM shape (its ViT-style fields describe the first attention stage; `blocks` counts
    the attention blocks, which LoRA and the CKA analysis see)."""
    return ModelSpec(name, hidden=shape.dims[1], blocks=sum(shape.depths[1:]), heads=shape.heads[0], global_attn=(),
                     image_size=shape.image_size, patch=shape.patch, out_channels=shape.d_model, window=shape.windows[0],
                     conv_stem=False, decoder_mlp=decoder_mlp, description=description, family="mobile-sam",
                     tinyvit=shape)


MODELS["mobile-sam"] = mobile_sam_spec(  # MobileSAM's build_sam_vit_t: tiny_vit_5m with the last merge at stride 1
    "mobile-sam", TinyVitShape(), 2048,
    "MobileSAM (TinyViT-5M encoder distilled from SAM ViT-H + SAM's decoder); weights cannot be downloaded here: "
    "start with --model /path/to/mobile_sam.pt")
MODELS["mobile-sam-toy"] = mobile_sam_spec(
    "mobile-sam-toy", TinyVitShape(dims=(16, 32, 48, 64), depths=(1, 1, 2, 1), heads=(1, 2, 2), windows=(7, 7, 7),
                                   d_model=32, image_size=256), 64,
    "MobileSAM architecture at test size (TinyViT 16-64 wide, 5 blocks, 256 px); random weights only (tests)")


def model_spec(name: str) -> ModelSpec:
    """The registered spec of `name`; `ModelError` listing the known names otherwise."""
    if name not in MODELS:
        raise ModelError(f"unknown model {name!r}; known models: {', '.join(MODELS)} (or pass a checkpoint path)")
    return MODELS[name]


def sam_config(spec: ModelSpec) -> SamConfig:
    """The transformers `SamConfig` of a spec (initializer range fixed to a usable 0.02)."""
    vision = SamVisionConfig(
        hidden_size=spec.hidden,
        output_channels=spec.out_channels,
        num_hidden_layers=spec.blocks,
        num_attention_heads=spec.heads,
        image_size=spec.image_size,
        patch_size=spec.patch,
        window_size=spec.window,
        global_attn_indexes=list(spec.global_attn),
        num_pos_feats=spec.out_channels // 2,
        initializer_range=INIT_STD,
    )
    prompt = SamPromptEncoderConfig(hidden_size=spec.out_channels, image_size=spec.image_size, patch_size=spec.patch)
    decoder = SamMaskDecoderConfig(
        hidden_size=spec.out_channels, mlp_dim=spec.decoder_mlp, iou_head_hidden_dim=spec.out_channels
    )
    return SamConfig(
        vision_config=vision.to_dict(),
        prompt_encoder_config=prompt.to_dict(),
        mask_decoder_config=decoder.to_dict(),
        initializer_range=INIT_STD,
    )


class ConvStem(nn.Sequential):
    """Three stride-2 3x3 convolutions replacing SAM's single patch conv (patch 8): helps small ViTs train.

    Input float[B, 3, S, S] normalised pixels; output float[B, hidden, S/8, S/8].
    """

    def __init__(self, hidden: int, patch: int) -> None:
        if patch != 8:
            raise ModelError(f"ConvStem is built for patch 8, got {patch}")
        c1, c2 = max(hidden // 4, 16), max(hidden // 2, 32)
        super().__init__(
            nn.Conv2d(3, c1, 3, stride=2, padding=1),
            nn.GELU(),
            nn.Conv2d(c1, c2, 3, stride=2, padding=1),
            nn.GELU(),
            nn.Conv2d(c2, hidden, 3, stride=2, padding=1),
        )


def _init_stem(stem: nn.Module) -> None:
    for m in stem.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
            nn.init.zeros_(m.bias)


def _fixed_fourier(model: SamModel, device: str | torch.device) -> None:
    pe = model.shared_image_embedding.positional_embedding
    if str(device) != "meta":
        with torch.no_grad():
            pe.normal_(0.0, FOURIER_SCALE)
    pe.requires_grad_(False)  # a fixed buffer in Meta's SAM


def build_model(name: str, *, device: str | torch.device = "cpu") -> SamModel:
    """A randomly initialised SamModel (HQSamModel for the `sam-hq` family, Sam2ImageModel for `sam2`,
    MobileSamModel for `mobile-sam`) of a
    registered architecture (weights are loaded separately).

    Args:
        name: registry name.
        device: where to allocate; "meta" builds the structure without allocating memory (e.g. ViT-H checks).
    """
    spec = model_spec(name)
    if spec.family == "mobile-sam":
        with torch.device(device):
            model = MobileSamModel(mobile_sam_config(spec.tinyvit, decoder_mlp=spec.decoder_mlp),  # type: ignore[arg-type]
                                   spec.tinyvit)
            _fixed_fourier(model, device)
        model.repsam_spec = spec  # type: ignore[attr-defined]
        return model.eval()
    if spec.family == "sam2":
        with torch.device(device):
            model = Sam2ImageModel(sam2_config(spec.sam2))  # type: ignore[arg-type]
        model.repsam_spec = spec  # type: ignore[attr-defined]
        return model.eval()
    config = sam_config(spec)
    with torch.device(device):
        if spec.family == "sam-hq":
            model = HQSamModel(hq_config(config, spec.hidden))
        else:
            model = SamModel(config)
        if spec.conv_stem:
            model.vision_encoder.patch_embed.projection = ConvStem(spec.hidden, spec.patch)
            if str(device) != "meta":
                _init_stem(model.vision_encoder.patch_embed.projection)
        _fixed_fourier(model, device)
    model.repsam_spec = spec  # type: ignore[attr-defined]
    return model.eval()


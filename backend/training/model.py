"""The model a run trains and a predictor uses: an adapted SamModel plus optional depth fusion.

`AdaptedSAM.embed(images, depth)` runs the (adapted) image encoder and fuses depth into the embedding;
`AdaptedSAM.decode(...)` runs prompt encoder + mask decoder on an embedding. Building one from a config:
`build_adapted(config, total_steps=...)`.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from backend.errors import ConfigError
from backend.models.adapters import apply_method, sam_model, trainable_breakdown, trainable_count
from backend.models.depth_fusion import DepthFusion, load_depth_weights
from backend.models.embedded import load_embedded
from backend.models.methods import get_method
from backend.models.state_dict import load_state_into
from backend.models.registry import build_model, model_spec
from backend.training.config import FinetuneConfig

__all__ = ["AdaptedSAM", "decode_prompts", "build_base", "build_adapted"]


class AdaptedSAM(nn.Module):
    """An adapted SamModel (`sam`: PeftModel or SamModel) and an optional `DepthFusion` (`fusion`).

    Args:
        sam: the adapted model (from `apply_method` or `load_adapted`).
        fusion: depth fusion module or None (RGB only).
        method: the adaptation method name (for reports).
    """

    def __init__(self, sam: nn.Module, fusion: DepthFusion | None, *, method: str) -> None:
        super().__init__()
        self.sam = sam
        self.fusion = fusion
        self.method = method
        spec = getattr(sam_model(sam), "repsam_spec", None) or getattr(sam, "repsam_spec", None)
        self.image_size = int(spec.image_size) if spec is not None else int(sam_model(sam).config.vision_config.image_size)
        self.mask_refine = spec.mask_refine if spec is not None else None  # its default edge-aware mask upscale
        self.square_input = spec is not None and spec.family == "sam2"  # SAM 2: square resize, packed embedding

    @property
    def uses_depth(self) -> bool:
        return self.fusion is not None

    def embed(self, images: torch.Tensor, depth: torch.Tensor | None = None) -> torch.Tensor:
        """images float[B, 3, S, S] normalised (prepare_image); depth float[B, 1, S, S] metres (depth_input) or None
        -> image embeddings float[B, C, h, w] (depth-fused when the model has fusion)."""
        # not get_image_embeddings(): transformers wraps it in torch.no_grad(), which would freeze the encoder
        emb = sam_model(self.sam).embed(images) if self.square_input else self.sam.vision_encoder(images)[0]
        if self.fusion is not None:
            if depth is None:
                raise ValueError("this model fuses depth: pass depth=depth_input(frame.depth, image_size) to embed()")
            emb = self.fusion(emb, depth)
        return emb

    def decode(self, emb: torch.Tensor, *, points: torch.Tensor | None = None, labels: torch.Tensor | None = None,
               boxes: torch.Tensor | None = None, masks: torch.Tensor | None = None, multimask: bool = False
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """Prompted masks from an embedding float[B, C, h, w].

        Args (model-input pixels): points float[B, P, N, 2] (x, y); labels int64[B, P, N] (1 pos, 0 neg);
        boxes float[B, P, 4] XYXY; masks float[B*P?, 1, 4h, 4w] low-res logits fed back (SAM's input_masks).

        Returns: low-res logits float[B, P, M, 4h, 4w] and predicted IoU float[B, P, M] (M = 3 if multimask).
        """
        return decode_prompts(self.sam, emb, points=points, labels=labels, boxes=boxes, masks=masks,
                              multimask=multimask)

    def trainable(self) -> dict[str, int]:
        """Exact trainable parameters: encoder, decoder, depth (fusion), other, total."""
        b = trainable_breakdown(self.sam)
        b["depth"] = trainable_count(self.fusion)
        b["total"] += b["depth"]
        return b


def decode_prompts(sam: nn.Module, emb: torch.Tensor, *, points: torch.Tensor | None = None,
                   labels: torch.Tensor | None = None, boxes: torch.Tensor | None = None,
                   masks: torch.Tensor | None = None, multimask: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """A SamModel's (or PeftModel's) prompt encoder + mask decoder on an embedding: see `AdaptedSAM.decode`."""
    out = sam(image_embeddings=emb, input_points=points, input_labels=labels, input_boxes=boxes,
              input_masks=masks, multimask_output=multimask)
    return out.pred_masks, out.iou_scores


def build_base(model: str, weights: str, *, base_seed: int = 0, image_size: int | None = None) -> nn.Module:
    """A base SamModel with its weights: "embedded" (shipped), "random" (seeded) or a safetensors path; run at
    `image_size` px (None = the architecture's own input; `backend.models.resize.at_input_size`)."""
    if model_spec(model).family == "sam-hq":
        raise ConfigError(f"fine-tuning {model} is not supported: this training loop decodes from SAM's embedding "
                          "alone, without HQ-SAM's early ViT features; fine-tune a SAM model (sam-tiny, sam-vit-*)")
    if weights == "embedded":
        base = load_embedded(model)
    else:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(base_seed)
            base = build_model(model)
        if weights != "random":
            base = load_state_into(base, Path(weights)).eval()
    if image_size is not None:
        from backend.models.resize import at_input_size

        base = at_input_size(base, image_size)
    return base


def build_adapted(cfg: FinetuneConfig, *, total_steps: int, base: nn.Module | None = None) -> AdaptedSAM:
    """The model to train for `cfg`: base weights, the adapter method (seeded by cfg.seed) and depth fusion."""
    if not get_method(cfg.adapter.method).trains and cfg.depth.enabled:
        raise ConfigError("FinetuneConfig.depth.enabled needs training: zero-shot cannot use an untrained depth head")
    base = base if base is not None else build_base(cfg.model, cfg.weights, base_seed=cfg.base_seed,
                                                     image_size=cfg.image_size)
    if cfg.depth.enabled and getattr(base, "square_input", False):
        raise ConfigError(f"{cfg.model}: depth fusion is not supported on SAM 2 (its embedding carries the "
                          "high-resolution maps too); fine-tune it RGB-only (depth.enabled=false)")
    C = int(getattr(base, "output_channels", None) or sam_model(base).config.vision_config.output_channels)
    sam = apply_method(base, cfg.adapter, total_steps=total_steps, seed=cfg.seed)
    fusion = None
    if cfg.depth.enabled:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed + 1)
            fusion = DepthFusion.from_config(C, cfg.depth)
        if cfg.depth.checkpoint:
            load_depth_weights(fusion, cfg.depth.checkpoint, encoder_only=True)
    return AdaptedSAM(sam, fusion, method=cfg.adapter.method)

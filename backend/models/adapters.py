"""Adaptation methods of SAM's image encoder: the model-side entry points (attach, count, match budgets, save,
load), each calling the method's hooks in the registry (backend.models.methods, one file per method), plus PEFT's
helpers the PEFT methods share (target regexes, module shapes, VeRA's rank).

Every adapter method trains the mask decoder too (`modules_to_save=["mask_decoder"]` for PEFT), so methods differ
only in how the encoder adapts.
"""

from __future__ import annotations

from pathlib import Path

import torch
from peft import PeftConfig
from torch import nn

from backend.errors import ConfigError
from backend.models.adapter_config import AdapterConfig
from backend.models.methods import PEFT_METHODS, Shapes, get_method
from backend.models.methods.adalora import orth_reg as adalora_orth_reg
from backend.models.methods.common import (PEFT_MIN_VERSION, block_key, module_shapes, require_peft, sam_model,
                                           target_regex)
from backend.models.methods.vera import vera_rank

__all__ = ["PEFT_MIN_VERSION", "require_peft", "vera_rank", "block_ranks", "block_key",
           "target_regex", "peft_config", "apply_method", "sam_model", "trainable_count", "trainable_breakdown",
           "encoder_params", "match_budget", "adalora_orth_reg", "save_adapted", "load_adapted", "module_shapes"]

_DECODER = "mask_decoder"
def block_ranks(cfg: AdapterConfig, blocks: int) -> dict[int, int]:
    """RepSAM/LoRA rank of every block (RepSAM: `cfg.ranks`, blocks missing from it get `cfg.rank`)."""
    m = get_method(cfg.method)
    return m.block_ranks(cfg, blocks) if hasattr(m, "block_ranks") else {b: cfg.rank for b in range(blocks)}


def peft_config(cfg: AdapterConfig, *, blocks: int, total_steps: int,
                shapes: list[list[tuple[int, int]]] | None = None) -> PeftConfig:
    """The PEFT config of a PEFT method (`cfg.method` in PEFT_METHODS).

    Args:
        cfg: adapter config.
        blocks: encoder depth of the model.
        total_steps: optimisation steps of the run (AdaLoRA's budget schedule needs them).
        shapes: `module_shapes` of the model (VeRA's rank fits the layer width; required for VeRA).
    """
    m = get_method(cfg.method)
    if not m.peft:
        raise ConfigError(f"AdapterConfig.method {cfg.method!r} is not a PEFT method ({PEFT_METHODS})")
    require_peft()
    return m.peft_config(cfg, blocks=blocks, total_steps=total_steps, shapes=shapes or [])


def apply_method(model: nn.Module, cfg: AdapterConfig, *, total_steps: int, seed: int) -> nn.Module:
    """Freeze a base SamModel and attach the method's trainable parts; returns the model to train.

    Args:
        model: a base transformers SamModel (consumed: PEFT wraps it in place).
        cfg: the method.
        total_steps: steps of the run (AdaLoRA's schedule).
        seed: torch seed of the adapter initialisation (LoRA A, VeRA projections, bottleneck adapter down).
    """
    method = get_method(cfg.method)
    if method.vit_only and not hasattr(sam_model(model).vision_encoder, "layers"):
        name = getattr(getattr(model, "repsam_spec", None), "name", type(sam_model(model)).__name__)
        raise ConfigError(f"AdapterConfig.method {cfg.method!r} hooks into SAM's plain ViT blocks, which {name} does "
                          "not have (its encoder's blocks change width by stage): use a PEFT method on the blocks' "
                          f"attention ({', '.join(PEFT_METHODS)}), decoder-only or full fine-tuning")
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        for p in model.parameters():
            p.requires_grad_(False)
        out = method.attach(model, cfg, total_steps=total_steps)
    if out is not model:
        out.repsam_spec = getattr(model, "repsam_spec", None)  # type: ignore[attr-defined]
    return out


def trainable_count(*modules: nn.Module | None) -> int:
    """Exact number of trainable (requires_grad) parameters, counted once each."""
    seen: set[int] = set()
    n = 0
    for m in modules:
        if m is None:
            continue
        for p in m.parameters():
            if p.requires_grad and id(p) not in seen:
                seen.add(id(p))
                n += p.numel()
    return n


def trainable_breakdown(model: nn.Module) -> dict[str, int]:
    """Trainable parameters by part: encoder (adapters or weights), mask decoder, other, total."""
    out = {"encoder": 0, "decoder": 0, "other": 0}
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        part = "decoder" if _DECODER in name else "encoder" if ("vision_encoder" in name or "sam_adapter" in name) \
            else "other"
        out[part] += p.numel()
    out["total"] = sum(out.values())
    return out


def encoder_params(cfg: AdapterConfig, shapes: Shapes) -> int:
    """Exact trainable encoder parameters of `cfg` on modules of `shapes` (from `module_shapes`), counted from
    shapes alone (AdaLoRA: at its initial rank, before pruning)."""
    return get_method(cfg.method).encoder_params(cfg, shapes)


def match_budget(method: str, budget: int, shapes: Shapes, *, base: AdapterConfig | None = None) -> AdapterConfig:
    """The config of `method` whose encoder trainable-parameter count is closest to `budget`.

    Args:
        method: a method with a size knob (`Method.size_field`: lora, dora, adalora, vera, bottleneck-adapter;
            RepSAM's budget is set by its RankPlan).
        budget: target number of trainable encoder parameters (e.g. `encoder_params` of uniform LoRA r=8).
        shapes: `module_shapes(model)`.
        base: other fields to keep (targets, alpha_ratio, ...).

    The count compared is the method's `budget_params` (AdaLoRA: its final budget at the target rank). A method
    whose knob is bounded on these layers (VeRA: its rank by the layer width) and cannot reach the budget is a
    `ConfigError` (compare it in its own configuration instead).
    """
    m = get_method(method)
    base = base or AdapterConfig(method="lora")
    if m.size_field is None:
        m.sized(base, 1)  # raises the ConfigError naming the methods that have one
    if budget < 1:
        raise ConfigError(f"match_budget: budget must be >= 1 parameter, got {budget}")

    def count(v: int) -> int:
        return m.budget_params(m.sized(base, v), shapes)

    top = m.max_size(shapes)
    if top is not None and count(top) < budget:
        raise ConfigError(f"match_budget: {method} reaches at most {count(top):,} encoder parameters on these layers "
                          f"({m.size_field} {top}, its limit), below the budget {budget:,}: compare {method} in its "
                          "own configuration")
    lo, hi = 1, 1
    while count(hi) < budget:
        hi = min(2 * hi, top) if top is not None else 2 * hi
    while hi - lo > 1:  # counts grow with the knob: bisect, then take the closer neighbour
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if count(mid) < budget else (lo, mid)
    best = min((lo, hi), key=lambda v: (abs(count(v) - budget), v))
    return m.sized(base, best)


def save_adapted(model: nn.Module, cfg: AdapterConfig, directory: Path) -> Path | None:
    """Write what the method trained into `directory` (adapter/ of a run; `Method.save`); None for zero-shot.

    PEFT methods: `save_pretrained` (loadable by plain `PeftModel.from_pretrained`); the others their own
    safetensors files (see each method's file in backend.models.methods).
    """
    return get_method(cfg.method).save(model, cfg, Path(directory))


def load_adapted(base: nn.Module, cfg: AdapterConfig, directory: Path) -> nn.Module:
    """Attach the trained parts saved by `save_adapted` to a fresh base SamModel (consumed); eval mode."""
    spec = getattr(base, "repsam_spec", None)
    out = get_method(cfg.method).load(base, cfg, Path(directory))
    if out is not base:
        out.repsam_spec = spec  # type: ignore[attr-defined]
    return out.eval()

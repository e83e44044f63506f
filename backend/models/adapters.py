"""Adaptation methods of SAM's image encoder, built through PEFT (LoRA, RepSAM, DoRA, AdaLoRA, VeRA), plus
a bottleneck adapter, full fine-tuning, decoder-only and zero-shot; exact trainable-parameter counts and
equal-budget matching.

Every adapter method puts its modules on the encoder's `attn.qkv` / `attn.proj` of every block and trains the
mask decoder (`modules_to_save=["mask_decoder"]`), so methods differ only in how the encoder adapts.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

import peft
import torch
from packaging.version import Version
from peft import AdaLoraConfig, LoraConfig, PeftConfig, PeftModel, VeraConfig, get_peft_model
from safetensors.torch import load_file
from torch import nn

from backend.data.imageio import atomic_write_bytes
from backend.errors import CheckpointError, ConfigError, ModelError
from backend.models.targets import block_pattern, encoder_blocks, targets_pattern
from backend.models.sam_adapter import (insert_sam_adapters, load_sam_adapter_state, sam_adapter_params,
                                        sam_adapter_state)
from backend.models.adapter_config import PEFT_METHODS, VERA_MAX_RANK, AdapterConfig

__all__ = ["PEFT_MIN_VERSION", "require_peft", "vera_rank",
           "target_regex", "peft_config", "apply_method", "sam_model", "trainable_count", "trainable_breakdown",
           "encoder_params", "match_budget", "adalora_orth_reg", "adalora_update", "save_adapted",
           "load_adapted", "module_shapes"]

_DECODER = "mask_decoder"
PEFT_MIN_VERSION = "0.15"  # older PEFT matches rank_pattern / alpha_pattern keys differently (RepSAM's ranks)


def require_peft(version: str | None = None) -> None:
    """Raise `ModelError` when the installed PEFT (or `version`) is older than PEFT_MIN_VERSION.

    Before 0.15 PEFT keyed `rank_pattern` by a different match rule, so RepSAM's per-block ranks could silently
    fall back to the default rank; the run would be mislabelled rather than fail."""
    v = version or peft.__version__
    if Version(v) < Version(PEFT_MIN_VERSION):
        raise ModelError(f"peft {v} is installed but RepSAM Studio needs peft>={PEFT_MIN_VERSION} (older versions "
                         f"key rank_pattern differently): pip install 'peft>={PEFT_MIN_VERSION}'")


def vera_rank(cfg: AdapterConfig, shapes: list[list[tuple[int, int]]]) -> int:
    """VeRA's shared projection rank on modules of `shapes`: `cfg.vera_rank`, or its own configuration
    (min(VERA_MAX_RANK, the narrowest layer width)) when None. `ConfigError` when above the narrowest width."""
    width = min(min(fin, fout) for blk in shapes for fin, fout in blk)
    r = cfg.vera_rank if cfg.vera_rank is not None else min(VERA_MAX_RANK, width)
    if r > width:
        raise ConfigError(f"AdapterConfig.vera_rank={r} exceeds the narrowest adapted layer's width ({width}): "
                          "VeRA's shared random projections would be rank-deficient; use vera_rank <= "
                          f"{width} or None (its own configuration)")
    return r


def _block_key(i: int, targets: tuple[str, ...]) -> str:
    return block_pattern(i, targets)  # SAM's ViT layers or SAM 2's Hiera blocks (backend.models.targets)


def target_regex(targets: tuple[str, ...] = ("qkv", "proj"), blocks: list[int] | None = None) -> str:
    """A PEFT `target_modules` regex (full match) for the attention projections of `blocks` (None = all)."""
    return targets_pattern(targets, blocks)


def module_shapes(model: nn.Module, targets: tuple[str, ...] = ("qkv", "proj")) -> list[list[tuple[int, int]]]:
    """Per block, the (in_features, out_features) of each targeted Linear of a (base) SamModel."""
    out = []
    for layer in encoder_blocks(sam_model(model)):
        mods = [getattr(layer.attn, t) for t in targets]
        out.append([(_base_linear(m).in_features, _base_linear(m).out_features) for m in mods])
    return out


def _base_linear(m: nn.Module) -> nn.Linear:
    return m.base_layer if hasattr(m, "base_layer") else m  # PEFT-wrapped or plain


def sam_model(model: nn.Module) -> nn.Module:
    """The underlying transformers SamModel of an adapted model (PeftModel or plain)."""
    return model.get_base_model() if isinstance(model, PeftModel) else model


def block_ranks(cfg: AdapterConfig, blocks: int) -> dict[int, int]:
    """RepSAM/LoRA rank of every block (RepSAM: `cfg.ranks`, blocks missing from it get `cfg.rank`)."""
    if cfg.method == "repsam":
        bad = [b for b in cfg.ranks or {} if b >= blocks]
        if bad:
            raise ConfigError(f"AdapterConfig.ranks names blocks {bad} but the model has {blocks} blocks (0..{blocks - 1})")
        return {b: int((cfg.ranks or {}).get(b, cfg.rank)) for b in range(blocks)}
    return {b: cfg.rank for b in range(blocks)}


def peft_config(cfg: AdapterConfig, *, blocks: int, total_steps: int,
                shapes: list[list[tuple[int, int]]] | None = None) -> PeftConfig:
    """The PEFT config of a PEFT method (`cfg.method` in PEFT_METHODS).

    Args:
        cfg: adapter config.
        blocks: encoder depth of the model.
        total_steps: optimisation steps of the run (AdaLoRA's budget schedule needs them).
        shapes: `module_shapes` of the model (VeRA's rank fits the layer width; required for VeRA).
    """
    require_peft()
    save = [_DECODER] if cfg.train_decoder else None
    targets = tuple(cfg.targets)
    if cfg.method in ("lora", "dora", "repsam"):
        ranks = block_ranks(cfg, blocks)
        used = [b for b, r in ranks.items() if r > 0]
        if not used:
            raise ConfigError("AdapterConfig.ranks gives every block rank 0: nothing would be adapted")
        r0 = cfg.rank
        rank_pattern = {_block_key(b, targets): r for b, r in ranks.items() if r > 0 and r != r0}
        alpha_pattern = {_block_key(b, targets): cfg.alpha_ratio * r for b, r in ranks.items() if r > 0 and r != r0}
        return LoraConfig(r=r0, lora_alpha=cfg.alpha_ratio * r0, target_modules=target_regex(targets, used),
                          rank_pattern=rank_pattern, alpha_pattern=alpha_pattern, lora_dropout=cfg.dropout,
                          use_dora=cfg.method == "dora", modules_to_save=save)
    if cfg.method == "adalora":
        t = max(int(total_steps), 1)
        tinit, tfinal = t // 10, t // 5
        if tinit >= t - tfinal:
            tinit, tfinal = 0, 0
        return AdaLoraConfig(init_r=cfg.adalora_init_r, target_r=cfg.adalora_target_r, total_step=t + 1,
                             tinit=tinit, tfinal=tfinal, deltaT=max(1, t // 20), orth_reg_weight=cfg.orth_reg_weight,
                             lora_alpha=cfg.alpha_ratio * cfg.adalora_target_r, lora_dropout=cfg.dropout,
                             target_modules=target_regex(targets), modules_to_save=save)
    if cfg.method == "vera":
        if shapes is None:
            raise ConfigError("peft_config: VeRA needs the model's module_shapes (its rank fits the layer width)")
        return VeraConfig(r=vera_rank(cfg, shapes), target_modules=target_regex(targets), vera_dropout=cfg.dropout,
                          modules_to_save=save)
    raise ConfigError(f"AdapterConfig.method {cfg.method!r} is not a PEFT method ({PEFT_METHODS})")


def apply_method(model: nn.Module, cfg: AdapterConfig, *, total_steps: int, seed: int) -> nn.Module:
    """Freeze a base SamModel and attach the method's trainable parts; returns the model to train.

    Args:
        model: a base transformers SamModel (consumed: PEFT wraps it in place).
        cfg: the method.
        total_steps: steps of the run (AdaLoRA's schedule).
        seed: torch seed of the adapter initialisation (LoRA A, VeRA projections, bottleneck adapter down).
    """
    blocks = len(encoder_blocks(model))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        if cfg.method == "full":
            for p in model.parameters():
                p.requires_grad_(True)
            # the prompt Fourier matrix is a fixed buffer in Meta's SAM: full fine-tuning leaves it alone too
            model.shared_image_embedding.positional_embedding.requires_grad_(False)
            return model
        for p in model.parameters():
            p.requires_grad_(False)
        if cfg.method == "zero-shot":
            return model
        if cfg.method == "decoder-only":  # the same decoder training as every method, no encoder adaptation
            for p in model.mask_decoder.parameters():
                p.requires_grad_(True)
            return model
        if cfg.method == "bottleneck-adapter":
            for p in insert_sam_adapters(model, cfg.adapter_width).parameters():
                p.requires_grad_(True)
            if cfg.train_decoder:
                for p in model.mask_decoder.parameters():
                    p.requires_grad_(True)
            return model
        shapes = module_shapes(model, tuple(cfg.targets))
        pm = get_peft_model(model, peft_config(cfg, blocks=blocks, total_steps=total_steps, shapes=shapes))
    pm.repsam_spec = getattr(model, "repsam_spec", None)  # type: ignore[attr-defined]
    return pm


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


def encoder_params(cfg: AdapterConfig, shapes: list[list[tuple[int, int]]]) -> int:
    """Exact trainable encoder parameters of `cfg` on modules of `shapes` (from `module_shapes`), counted from
    shapes alone (AdaLoRA: at its initial rank, before pruning)."""
    m = cfg.method
    if m in ("zero-shot", "decoder-only"):
        return 0
    if m == "bottleneck-adapter":
        return sam_adapter_params(shapes[0][-1][1], cfg.adapter_width, len(shapes))
    if m == "full":
        raise ConfigError("full fine-tuning has no adapter budget: count the model's parameters instead")
    ranks = block_ranks(cfg, len(shapes))
    r_vera = vera_rank(cfg, shapes) if m == "vera" else 0
    n = 0
    for b, mods in enumerate(shapes):
        for fin, fout in mods:
            if m in ("lora", "repsam"):
                n += ranks[b] * (fin + fout)
            elif m == "dora":
                n += ranks[b] * (fin + fout) + fout
            elif m == "adalora":
                n += cfg.adalora_init_r * (fin + fout + 1)
            elif m == "vera":
                n += r_vera + fout
    return n


def match_budget(method: str, budget: int, shapes: list[list[tuple[int, int]]], *,
                 base: AdapterConfig | None = None) -> AdapterConfig:
    """The config of `method` whose encoder trainable-parameter count is closest to `budget`.

    Args:
        method: lora | dora | adalora | vera | bottleneck-adapter (RepSAM's budget is set by its RankPlan).
        budget: target number of trainable encoder parameters (e.g. `encoder_params` of uniform LoRA r=8).
        shapes: `module_shapes(model)`.
        base: other fields to keep (targets, alpha_ratio, ...).

    AdaLoRA is matched on its final budget (target rank), starting from init_r = ceil(1.5 * target). VeRA is
    matched only up to the layer width (its rank cannot exceed it): a budget it cannot reach is a `ConfigError`
    (compare VeRA in its own configuration instead).
    """
    base = base or AdapterConfig(method="lora")
    field = {"lora": "rank", "dora": "rank", "vera": "vera_rank", "bottleneck-adapter": "adapter_width",
             "adalora": "adalora_target_r"}.get(method)
    if field is None:
        raise ConfigError(f"match_budget: method {method!r} has no single size knob; use lora, dora, adalora, "
                          "vera or bottleneck-adapter")
    if budget < 1:
        raise ConfigError(f"match_budget: budget must be >= 1 parameter, got {budget}")

    def cfg_of(v: int) -> AdapterConfig:
        if method == "adalora":
            return replace(base, method=method, adalora_target_r=v, adalora_init_r=max(v, math.ceil(1.5 * v)))
        return replace(base, method=method, **{field: v})

    def count(v: int) -> int:
        c = cfg_of(v)
        if method == "adalora":  # final budget: target_r per module
            return encoder_params(replace(c, adalora_init_r=v), shapes)
        return encoder_params(c, shapes)

    if method == "vera":
        width = min(min(fin, fout) for blk in shapes for fin, fout in blk)
        if count(width) < budget:
            raise ConfigError(f"match_budget: VeRA reaches at most {count(width):,} encoder parameters on these "
                              f"layers (rank {width}, their width), below the budget {budget:,}: compare VeRA in its "
                              "own configuration (vera_rank=None)")
    lo, hi = 1, 1
    while count(hi) < budget:
        hi = min(2 * hi, width) if method == "vera" else 2 * hi
    while hi - lo > 1:  # counts grow with the knob: bisect, then take the closer neighbour
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if count(mid) < budget else (lo, mid)
    best = min((lo, hi), key=lambda v: (abs(count(v) - budget), v))
    return cfg_of(best)


def adalora_orth_reg(model: nn.Module) -> torch.Tensor:
    """AdaLoRA's orthogonal regulariser mean_k ||P_k P_kᵀ - I||_F over lora_A / lora_B (as PEFT adds it to
    `.loss`, which SamModel does not return). Scalar tensor (0 when there are no AdaLoRA parameters)."""
    terms = []
    for n, p in model.named_parameters():
        if p.requires_grad and ("lora_A" in n or "lora_B" in n) and p.numel():
            cov = p @ p.T if "lora_A" in n else p.T @ p
            terms.append(torch.linalg.matrix_norm(cov - torch.eye(cov.shape[0], device=cov.device, dtype=cov.dtype)))
    if not terms:
        return torch.zeros(())
    return torch.stack(terms).mean()


def adalora_update(model: nn.Module, step: int) -> None:
    """AdaLoRA's budget update; call after backward and optimizer.step(), before zero_grad()."""
    model.base_model.update_and_allocate(step)


def _atomic_safetensors(state: dict[str, torch.Tensor], path: Path) -> None:
    from safetensors.torch import save

    atomic_write_bytes(path, save({k: v.detach().cpu().contiguous().clone() for k, v in state.items()}))


def save_adapted(model: nn.Module, cfg: AdapterConfig, directory: Path) -> Path | None:
    """Write what the method trained into `directory` (adapter/ of a run); None for zero-shot.

    PEFT methods: `save_pretrained` (adapter_config.json + adapter_model.safetensors, loadable by plain
    `PeftModel.from_pretrained`). Bottleneck adapter: sam_adapter.safetensors + mask_decoder.safetensors +
    sam_adapter.json. Full: model.safetensors (every weight).
    """
    directory = Path(directory)
    if cfg.method == "zero-shot":
        return None
    directory.mkdir(parents=True, exist_ok=True)
    if cfg.method in PEFT_METHODS:
        tmp = directory.with_name(directory.name + ".tmp")
        model.save_pretrained(str(tmp))
        for f in tmp.iterdir():  # per-file atomic replace into the final folder
            f.replace(directory / f.name)
        tmp.rmdir()
    elif cfg.method == "decoder-only":
        _atomic_safetensors(model.mask_decoder.state_dict(), directory / "mask_decoder.safetensors")
    elif cfg.method == "bottleneck-adapter":
        _atomic_safetensors(sam_adapter_state(model), directory / "sam_adapter.safetensors")
        _atomic_safetensors(model.mask_decoder.state_dict(), directory / "mask_decoder.safetensors")
        atomic_write_bytes(directory / "sam_adapter.json", json.dumps({"width": cfg.adapter_width}).encode())
    else:  # full
        _atomic_safetensors(model.state_dict(), directory / "model.safetensors")
    return directory


def _load_st(path: Path) -> dict[str, torch.Tensor]:
    if not path.exists():
        raise CheckpointError(f"{path} is missing: the run folder is incomplete (re-run or re-export the run)")
    try:
        return load_file(str(path))
    except Exception as e:  # safetensors raises several types for corrupt files
        raise CheckpointError(f"{path} is not a readable safetensors file ({e})") from e


def load_adapted(base: nn.Module, cfg: AdapterConfig, directory: Path) -> nn.Module:
    """Attach the trained parts saved by `save_adapted` to a fresh base SamModel (consumed); eval mode."""
    directory = Path(directory)
    if cfg.method == "zero-shot":
        return base.eval()
    if cfg.method in PEFT_METHODS:
        if not (directory / "adapter_config.json").exists():
            raise CheckpointError(f"{directory} has no adapter_config.json: not a PEFT adapter folder")
        spec = getattr(base, "repsam_spec", None)
        with warnings.catch_warnings():
            # AdaLoRA saves its pruned ranks as rank_pattern keys "<module>.lora_E"; PEFT resizes the modules by them
            # on load, but first warns that those keys name no module (they name a parameter): not a problem
            warnings.filterwarnings("ignore", message="The following rank_pattern keys did not match",
                                    category=RuntimeWarning)
            pm = PeftModel.from_pretrained(base, str(directory))
        pm.repsam_spec = spec  # type: ignore[attr-defined]
        return pm.eval()
    if cfg.method == "decoder-only":
        base.mask_decoder.load_state_dict(_load_st(directory / "mask_decoder.safetensors"))
        return base.eval()
    if cfg.method == "bottleneck-adapter":
        meta: dict[str, Any] = json.loads((directory / "sam_adapter.json").read_text())
        insert_sam_adapters(base, int(meta["width"]))
        load_sam_adapter_state(base, _load_st(directory / "sam_adapter.safetensors"))
        base.mask_decoder.load_state_dict(_load_st(directory / "mask_decoder.safetensors"))
        return base.eval()
    state = _load_st(directory / "model.safetensors")
    missing, unexpected = base.load_state_dict(state, strict=False)
    if unexpected or [k for k in missing if "shared_embedding" not in k]:
        raise ModelError(f"{directory / 'model.safetensors'} does not match the base model "
                         f"(missing {missing[:3]}, unexpected {unexpected[:3]})")
    return base.eval()

"""How SAM's image encoder adapts: the method names and `AdapterConfig` (torch-free).

Light on purpose (no torch, no PEFT): the job queue validates fine-tuning configs at submit time, and both the
model layer (`backend.models.adapters` builds the method) and the training layer (`FinetuneConfig.adapter`)
read it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from backend.config_json import JsonConfig, require
from backend.errors import ConfigError
from backend.models.methods import METHODS, PEFT_METHODS, get_method, method_names

__all__ = ["METHODS", "PEFT_METHODS", "TARGETS", "LEGACY_METHODS", "VERA_MAX_RANK", "MAX_RANK", "AdapterConfig"]

# METHODS / PEFT_METHODS come from the method registry (backend.models.methods, one file per method).
# Older names still accepted (saved runs, cells, job specs), mapped to the current name on load. "sam-adapter" was
# a plain bottleneck MLP after each block's attention, not Chen et al.'s (2023) SAM-Adapter (task-specific
# high-frequency + patch-embedding prompts added before every block, now `sam-adapter-chen`), so it is called what
# it is, and a saved run of the old name still loads as the method it trained.
LEGACY_METHODS = {"sam-adapter": "bottleneck-adapter"}
VERA_MAX_RANK = 256  # VeRA's own choice for ViT-B/RoBERTa-base; capped at the layer width (vera_rank=None)
# Largest rank / adapter width a config may ask for: above the widest SAM layer (ViT-H, 1280) a rank adds no capacity
# and only allocates (r = 10^6 would need ~15 GB before failing).
MAX_RANK = 2048
MAX_BLOCKS = 256  # block indices of `ranks` (ViT-H has 32 blocks)
TARGETS = ("qkv", "proj")


@dataclass
class AdapterConfig(JsonConfig):
    """How the image encoder adapts (the mask decoder is trained in every method except zero-shot).

    Args:
        method: one of METHODS. `zero-shot` trains nothing; `decoder-only` trains the mask decoder with the encoder
            frozen (the positive control every encoder adapter is compared with); `full` trains every weight; the PEFT methods put
            adapters on the encoder's `attn.qkv` / `attn.proj` of every block; `bottleneck-adapter` adds a residual
            bottleneck MLP after each block's attention (the legacy name `sam-adapter` is read as this: it is not
            Chen et al.'s SAM-Adapter design, which is `sam-adapter-chen`: prompts from the patch embedding and the
            image's high frequencies added to every block's input). Each method is one file of
            backend.models.methods.
        rank: LoRA / DoRA rank of every block (and RepSAM's rank of a block missing from `ranks`).
        ranks: RepSAM's per-block ranks {block index: r} (from `RankPlan.ranks`); required for `repsam`.
        alpha_ratio: LoRA alpha = alpha_ratio * r per block (alpha_pattern), so ranks do not change the scaling.
        vera_rank: VeRA's shared random projection rank (VeRA trains only the scaling vectors); None = its own
            configuration, min(VERA_MAX_RANK, the narrowest targeted layer's width). A rank above the width is
            refused when the model is built (the shared projections could not be of full rank).
        adapter_width: bottleneck-adapter width.
        adalora_init_r, adalora_target_r: AdaLoRA starting rank per module and average final rank.
        orth_reg_weight: AdaLoRA's orthogonal regulariser weight (added to our loss by hand).
        targets: which attention projections get adapters (`qkv`, `proj`).
        train_decoder: train the mask decoder too (modules_to_save); the project's methods all do.
        dropout: LoRA dropout.
        sam_adapter_scale: SAM-Adapter (`sam-adapter-chen`) width = encoder width // scale (theirs: 32). Left out of
            the JSON at its default, so the configs (and study cell keys) of every other method stay as they were.
    """

    _omit_at_default: ClassVar[dict[str, Any]] = {"sam_adapter_scale": 32}

    method: str = "lora"
    rank: int = 8
    ranks: dict[int, int] | None = None
    alpha_ratio: float = 2.0
    vera_rank: int | None = None
    adapter_width: int = 24
    adalora_init_r: int = 12
    adalora_target_r: int = 8
    orth_reg_weight: float = 0.5
    targets: tuple[str, ...] = TARGETS
    train_decoder: bool = True
    dropout: float = 0.0
    sam_adapter_scale: int = 32

    def to_dict(self) -> dict[str, Any]:
        d = super().to_dict()
        for k, v in self._omit_at_default.items():
            if d.get(k) == v:
                del d[k]
        return d

    def __post_init__(self) -> None:
        c = "AdapterConfig"
        self.method = LEGACY_METHODS.get(self.method, self.method)
        require(isinstance(self.method, str) and self.method in method_names(), c, "method",
                f"must be one of {method_names()}, got {self.method!r}")
        for f in ("rank", "vera_rank", "adapter_width", "adalora_init_r", "adalora_target_r"):
            v = getattr(self, f)
            if f == "vera_rank" and v is None:
                continue
            require(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= MAX_RANK, c, f,
                    f"must be an integer in [1, {MAX_RANK}], got {v!r}")
        require(self.adalora_target_r <= self.adalora_init_r, c, "adalora_target_r",
                 f"must be <= adalora_init_r ({self.adalora_init_r}), got {self.adalora_target_r}")
        require(self.alpha_ratio > 0, c, "alpha_ratio", f"must be > 0, got {self.alpha_ratio}")
        require(self.orth_reg_weight >= 0, c, "orth_reg_weight", f"must be >= 0, got {self.orth_reg_weight}")
        require(0 <= self.dropout < 1, c, "dropout", f"must be in [0, 1), got {self.dropout}")
        self.targets = tuple(self.targets)
        require(bool(self.targets) and all(t in TARGETS for t in self.targets), c, "targets",
                 f"must be a non-empty subset of {TARGETS}, got {self.targets!r}")
        if self.ranks is not None:
            try:
                self.ranks = {int(k): int(v) for k, v in dict(self.ranks).items()}
            except (TypeError, ValueError) as e:
                raise ConfigError(f"{c}.ranks must map block index -> rank (integers), got {self.ranks!r}") from e
            bad = {k: v for k, v in self.ranks.items() if not (0 <= k < MAX_BLOCKS and 0 <= v <= MAX_RANK)}
            require(not bad, c, "ranks", f"must hold block indices in [0, {MAX_BLOCKS}) and ranks in "
                    f"[0, {MAX_RANK}], got {dict(list(bad.items())[:5])}")
        get_method(self.method).check(self)

    @classmethod
    def from_plan(cls, plan: Any, **kw: Any) -> "AdapterConfig":
        """RepSAM's config from a `RankPlan` (backend.analysis.allocation) or a plain {block: rank} dict."""
        ranks = getattr(plan, "ranks", plan)
        return cls(method="repsam", ranks=dict(ranks), **kw)

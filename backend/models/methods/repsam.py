"""`repsam`: LoRA with per-block ranks from a CKA `RankPlan` (backend.analysis.allocation), alpha = alpha_ratio * r
per block so a rank does not change the scaling. `AdapterConfig.ranks` is required; a block missing from it gets
`AdapterConfig.rank`, a block of rank 0 no adapter."""

from __future__ import annotations

from typing import TYPE_CHECKING

from backend.config_json import require
from backend.errors import ConfigError
from backend.models.methods import register
from backend.models.methods.lora import Lora

if TYPE_CHECKING:
    from backend.models.adapter_config import AdapterConfig


class RepSAM(Lora):
    name = "repsam"
    label = "RepSAM"
    order = 40
    size_field = None  # its budget is set by its RankPlan
    budget_matched = False
    rank_plan = True

    def check(self, cfg: AdapterConfig) -> None:
        require(bool(cfg.ranks), "AdapterConfig", "ranks",
                "is required for method 'repsam': pass RankPlan.ranks (see backend.analysis.allocation)")

    def block_ranks(self, cfg: AdapterConfig, blocks: int) -> dict[int, int]:
        bad = [b for b in cfg.ranks or {} if b >= blocks]
        if bad:
            raise ConfigError(f"AdapterConfig.ranks names blocks {bad} but the model has {blocks} blocks "
                              f"(0..{blocks - 1})")
        return {b: int((cfg.ranks or {}).get(b, cfg.rank)) for b in range(blocks)}


register(RepSAM())

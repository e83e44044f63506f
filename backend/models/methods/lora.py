"""`lora`: LoRA (Hu et al. 2022) through PEFT on the encoder's attention projections, one rank for every block
(`AdapterConfig.rank`), alpha = alpha_ratio * r. RepSAM and DoRA build on it (repsam.py, dora.py)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from backend.errors import ConfigError
from backend.models.methods import Shapes, register
from backend.models.methods.common import PeftMethod, block_key, target_regex

if TYPE_CHECKING:
    from peft import PeftConfig

    from backend.models.adapter_config import AdapterConfig


class Lora(PeftMethod):
    name = "lora"
    label = "LoRA"
    order = 30
    size_field = "rank"
    budget_matched = True
    use_dora = False  # DoRA: LoRA plus a trained magnitude vector per output feature

    def block_ranks(self, cfg: AdapterConfig, blocks: int) -> dict[int, int]:
        """The rank of every block (LoRA / DoRA: `cfg.rank` everywhere)."""
        return {b: cfg.rank for b in range(blocks)}

    def peft_config(self, cfg: AdapterConfig, *, blocks: int, total_steps: int, shapes: Shapes) -> PeftConfig:
        from peft import LoraConfig

        targets = tuple(cfg.targets)
        ranks = self.block_ranks(cfg, blocks)
        used = [b for b, r in ranks.items() if r > 0]
        if not used:
            raise ConfigError("AdapterConfig.ranks gives every block rank 0: nothing would be adapted")
        r0 = cfg.rank
        rank_pattern = {block_key(b, targets): r for b, r in ranks.items() if r > 0 and r != r0}
        alpha_pattern = {block_key(b, targets): cfg.alpha_ratio * r for b, r in ranks.items() if r > 0 and r != r0}
        return LoraConfig(r=r0, lora_alpha=cfg.alpha_ratio * r0, target_modules=target_regex(targets, used),
                          rank_pattern=rank_pattern, alpha_pattern=alpha_pattern, lora_dropout=cfg.dropout,
                          use_dora=self.use_dora, modules_to_save=["mask_decoder"] if cfg.train_decoder else None)

    def encoder_params(self, cfg: AdapterConfig, shapes: Shapes) -> int:
        """sum over blocks b and targeted layers (fin, fout) of r_b * (fin + fout) (+ fout for DoRA's magnitudes)."""
        ranks = self.block_ranks(cfg, len(shapes))
        return sum(ranks[b] * (fin + fout) + (fout if self.use_dora else 0)
                   for b, mods in enumerate(shapes) for fin, fout in mods)


register(Lora())

"""`vera`: VeRA (Kopiczko et al. 2024) through PEFT: shared frozen random projections of rank r, only the scaling
vectors train. Its own configuration by default (r = min(VERA_MAX_RANK, the narrowest targeted layer's width)); a
rank above that width is refused (the shared projections could not be of full rank)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from backend.errors import ConfigError
from backend.models.methods import Shapes, register
from backend.models.methods.common import PeftMethod, target_regex

if TYPE_CHECKING:
    from peft import PeftConfig

    from backend.models.adapter_config import AdapterConfig

__all__ = ["Vera", "vera_rank"]


def vera_rank(cfg: AdapterConfig, shapes: Shapes) -> int:
    """VeRA's shared projection rank on modules of `shapes`: `cfg.vera_rank`, or its own configuration
    (min(VERA_MAX_RANK, the narrowest layer width)) when None. `ConfigError` when above the narrowest width."""
    from backend.models.adapter_config import VERA_MAX_RANK

    width = min(min(fin, fout) for blk in shapes for fin, fout in blk)
    r = cfg.vera_rank if cfg.vera_rank is not None else min(VERA_MAX_RANK, width)
    if r > width:
        raise ConfigError(f"AdapterConfig.vera_rank={r} exceeds the narrowest adapted layer's width ({width}): "
                          "VeRA's shared random projections would be rank-deficient; use vera_rank <= "
                          f"{width} or None (its own configuration)")
    return r


class Vera(PeftMethod):
    name = "vera"
    label = "VeRA"
    order = 70
    size_field = "vera_rank"
    high_lr = True

    def peft_config(self, cfg: AdapterConfig, *, blocks: int, total_steps: int, shapes: Shapes) -> PeftConfig:
        from peft import VeraConfig


        if not shapes:
            raise ConfigError("peft_config: VeRA needs the model's module_shapes (its rank fits the layer width)")
        return VeraConfig(r=vera_rank(cfg, shapes), target_modules=target_regex(tuple(cfg.targets)),
                          vera_dropout=cfg.dropout, modules_to_save=["mask_decoder"] if cfg.train_decoder else None)

    def encoder_params(self, cfg: AdapterConfig, shapes: Shapes) -> int:
        """r + fout per module (the scaling vectors d of length r and b of length fout)."""
        r = vera_rank(cfg, shapes)
        return sum(r + fout for mods in shapes for _fin, fout in mods)

    def max_size(self, shapes: Shapes) -> int:
        return min(min(fin, fout) for blk in shapes for fin, fout in blk)


register(Vera())

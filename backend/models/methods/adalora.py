"""`adalora`: AdaLoRA (Zhang et al. 2023) through PEFT: SVD-form adapters starting at `adalora_init_r` per module,
pruned during training to an average `adalora_target_r`. Its two training-loop parts live here: the orthogonal
regulariser (added to our loss: SamModel returns no `.loss` for PEFT to add it to) and the after-step budget update
(`update_and_allocate`), plus the rank allocator's state an exact resume needs."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING, Any

from backend.models.methods import Shapes, register
from backend.models.methods.common import PeftMethod, target_regex

if TYPE_CHECKING:
    from peft import PeftConfig
    from torch import Tensor, nn

    from backend.models.adapter_config import AdapterConfig

__all__ = ["AdaLora", "orth_reg"]


def orth_reg(model: nn.Module) -> Tensor:
    """AdaLoRA's orthogonal regulariser mean_k ||P_k P_kᵀ - I||_F over the trainable lora_A / lora_B (as PEFT adds it
    to `.loss`). Scalar tensor (0 when there are no AdaLoRA parameters)."""
    import torch

    terms = []
    for n, p in model.named_parameters():
        if p.requires_grad and ("lora_A" in n or "lora_B" in n) and p.numel():
            cov = p @ p.T if "lora_A" in n else p.T @ p
            terms.append(torch.linalg.matrix_norm(cov - torch.eye(cov.shape[0], device=cov.device, dtype=cov.dtype)))
    if not terms:
        return torch.zeros(())
    return torch.stack(terms).mean()


class AdaLora(PeftMethod):
    name = "adalora"
    label = "AdaLoRA"
    order = 60
    size_field = "adalora_target_r"
    budget_matched = True

    def peft_config(self, cfg: AdapterConfig, *, blocks: int, total_steps: int, shapes: Shapes) -> PeftConfig:
        """Its budget schedule over the run's `total_steps`: warmup tinit = t/10, final tfinal = t/5, deltaT = t/20."""
        from peft import AdaLoraConfig

        t = max(int(total_steps), 1)
        tinit, tfinal = t // 10, t // 5
        if tinit >= t - tfinal:
            tinit, tfinal = 0, 0
        return AdaLoraConfig(init_r=cfg.adalora_init_r, target_r=cfg.adalora_target_r, total_step=t + 1,
                             tinit=tinit, tfinal=tfinal, deltaT=max(1, t // 20), orth_reg_weight=cfg.orth_reg_weight,
                             lora_alpha=cfg.alpha_ratio * cfg.adalora_target_r, lora_dropout=cfg.dropout,
                             target_modules=target_regex(tuple(cfg.targets)),
                             modules_to_save=["mask_decoder"] if cfg.train_decoder else None)

    def encoder_params(self, cfg: AdapterConfig, shapes: Shapes) -> int:
        """At its initial rank, before pruning: init_r * (fin + fout + 1) per module (A, B and the singular values)."""
        return sum(cfg.adalora_init_r * (fin + fout + 1) for mods in shapes for fin, fout in mods)

    def sized(self, base: AdapterConfig, value: int) -> AdapterConfig:
        """Matched on its final budget (target rank `value`), starting from init_r = ceil(1.5 * target)."""
        return replace(base, method=self.name, adalora_target_r=value,
                       adalora_init_r=max(value, math.ceil(1.5 * value)))

    def budget_params(self, cfg: AdapterConfig, shapes: Shapes) -> int:
        return self.encoder_params(replace(cfg, adalora_init_r=cfg.adalora_target_r), shapes)

    def extra_loss(self, model: nn.Module, cfg: AdapterConfig) -> tuple[Tensor, dict[str, float]] | None:
        if cfg.orth_reg_weight <= 0:
            return None
        reg = orth_reg(model)
        return cfg.orth_reg_weight * reg, {"orth_reg": float(reg.detach())}

    def after_step(self, model: nn.Module, step: int) -> None:
        """AdaLoRA's budget update (PEFT's `update_and_allocate`)."""
        model.base_model.update_and_allocate(step)

    def checkpoint_state(self, model: nn.Module) -> dict[str, Any]:
        """The rank allocator's importance averages and the pruned rank pattern."""
        ra = model.base_model.rankallocator
        cp = lambda d: {k: v.detach().cpu().clone() for k, v in d.items()}  # noqa: E731
        pc = model.peft_config[model.active_adapter]
        return {"ipt": cp(ra.ipt), "exp_avg_ipt": cp(ra.exp_avg_ipt), "exp_avg_unc": cp(ra.exp_avg_unc),
                "rank_pattern": pc.rank_pattern}

    def restore_state(self, model: nn.Module, state: dict[str, Any] | None, device: Any) -> None:
        if not state:
            return
        ra = model.base_model.rankallocator
        for k in ("ipt", "exp_avg_ipt", "exp_avg_unc"):
            getattr(ra, k).clear()
            getattr(ra, k).update({n: v.to(device) for n, v in state[k].items()})
        model.peft_config[model.active_adapter].rank_pattern = state["rank_pattern"]


register(AdaLora())

"""bench/bench_adapter_motion.py reads each adapted layer's weight change by probing it with the identity: that
must equal PEFT's own ΔW (LoRA, AdaLoRA) and be zero at LoRA's initialisation."""

from __future__ import annotations

import pytest
import torch

from backend.models.adapters import apply_method
from backend.models.registry import build_model
from backend.training.config import AdapterConfig
from bench.bench_adapter_motion import weight_motion


@pytest.mark.parametrize("cfg", [AdapterConfig(method="lora", rank=4),
                                 AdapterConfig(method="adalora", adalora_init_r=4, adalora_target_r=2)],
                         ids=lambda c: c.method)
def test_identity_probe_reads_peft_delta_weight(cfg):
    torch.manual_seed(0)
    model = apply_method(build_model("sam-tiny"), cfg, total_steps=10, seed=0).eval()
    if cfg.method == "lora":
        assert all(x["delta_fro"] == 0 for x in weight_motion(model))  # B starts at zero
    with torch.no_grad():
        for n, p in model.named_parameters():
            if "lora_" in n:
                p.add_(torch.randn_like(p) * 0.05)
    got = {x["layer"]: x for x in weight_motion(model)}
    want = {n.split("vision_encoder.")[-1]: m for n, m in model.named_modules()
            if hasattr(m, "get_delta_weight") and "vision_encoder" in n}
    assert len(got) == len(want) == 24  # qkv + proj of sam-tiny's 12 blocks
    for name, m in want.items():
        assert got[name]["delta_fro"] == pytest.approx(float(m.get_delta_weight("default").detach().norm()),
                                                        rel=1e-4)
        assert got[name]["weight_fro"] == pytest.approx(float(m.base_layer.weight.norm()), rel=1e-6)

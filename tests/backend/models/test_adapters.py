"""PEFT method builders on a real random sam-tiny: exact trainable counts, RepSAM per-block ranks/alphas,
budget matching, identity at init, save/load through plain PEFT, AdaLoRA's regulariser."""

from __future__ import annotations

import pytest
import torch
from peft import PeftModel

from backend.errors import ConfigError
from backend.models.adapters import (adalora_orth_reg, apply_method, encoder_params, load_adapted, match_budget,
                                     module_shapes, sam_model, save_adapted, trainable_breakdown)
from backend.models.registry import build_model
from backend.models.resize import at_input_size
from backend.training.config import AdapterConfig

RANKS = {0: 16, 1: 16, 2: 16, 3: 16, 4: 8, 5: 8, 6: 8, 7: 8, 8: 4, 9: 4, 10: 4, 11: 0}


S = 128  # the input side the decoding tests run sam-tiny at (its own is 384; 9x fewer tokens, same adapters)


def _base(seed: int = 0, *, image_size: int | None = None):
    """Random sam-tiny (seeded), at its own input size or at `image_size` (position embeddings interpolated)."""
    torch.manual_seed(seed)
    model = build_model("sam-tiny")
    return model if image_size is None else at_input_size(model, image_size)


def _decode(model, x, pts):
    emb = sam_model(model).vision_encoder(x)[0]
    out = model(image_embeddings=emb, input_points=pts, input_labels=torch.ones(*pts.shape[:3], dtype=torch.long),
                multimask_output=True)
    return out.pred_masks


@pytest.fixture(scope="module")
def shapes():
    return module_shapes(_base())


@pytest.mark.parametrize("cfg", [
    AdapterConfig(method="lora", rank=4),
    AdapterConfig(method="dora", rank=3),
    AdapterConfig(method="adalora", adalora_init_r=6, adalora_target_r=4),
    AdapterConfig(method="vera", vera_rank=32),
    AdapterConfig(method="bottleneck-adapter", adapter_width=8),
    AdapterConfig(method="repsam", ranks=RANKS),
], ids=lambda c: c.method)
def test_trainable_counts_match_shapes_and_decoder_is_trained(cfg, shapes):
    base = _base()
    n_decoder = sum(p.numel() for p in base.mask_decoder.parameters())
    model = apply_method(base, cfg, total_steps=10, seed=0)
    b = trainable_breakdown(model)
    assert b["encoder"] == encoder_params(cfg, shapes) > 0
    assert b["decoder"] == n_decoder  # modules_to_save=["mask_decoder"] trains the whole decoder copy
    assert b["other"] == 0
    assert b["total"] == sum(p.numel() for p in model.parameters() if p.requires_grad)


def test_full_and_zero_shot():
    base = _base()
    n = sum(p.numel() for p in base.parameters())
    fourier = base.shared_image_embedding.positional_embedding.numel()  # fixed, as in Meta's SAM
    full = apply_method(base, AdapterConfig(method="full"), total_steps=1, seed=0)
    assert trainable_breakdown(full)["total"] == n - fourier
    assert not full.shared_image_embedding.positional_embedding.requires_grad
    z = apply_method(_base(), AdapterConfig(method="zero-shot"), total_steps=1, seed=0)
    assert trainable_breakdown(z)["total"] == 0


def test_repsam_ranks_and_alpha_pattern_per_block():
    model = apply_method(_base(), AdapterConfig(method="repsam", ranks=RANKS, rank=8), total_steps=1, seed=0)
    layers = sam_model(model).vision_encoder.layers
    for i, r in RANKS.items():
        for t in ("qkv", "proj"):
            mod = getattr(layers[i].attn, t)
            if r == 0:
                assert not hasattr(mod, "lora_A"), f"block {i} has rank 0 and must stay plain"
                continue
            assert mod.lora_A["default"].weight.shape[0] == r
            assert mod.scaling["default"] == pytest.approx(2.0)  # alpha = 2r: ranks never change the scaling


def test_repsam_rejects_blocks_outside_the_model():
    with pytest.raises(ConfigError, match="ranks"):
        apply_method(_base(), AdapterConfig(method="repsam", ranks={12: 4}), total_steps=1, seed=0)


@pytest.mark.parametrize("method", ["lora", "dora", "vera", "bottleneck-adapter", "adalora"])
def test_match_budget_picks_the_closest_size(method, shapes):
    budget = encoder_params(AdapterConfig(method="lora", rank=8), shapes)  # 73,728 on sam-tiny
    if method == "vera":  # VeRA tops out at rank = width (128 on sam-tiny): 9,216 parameters
        budget = encoder_params(AdapterConfig(method="vera", vera_rank=50), shapes)
    cfg = match_budget(method, budget, shapes)
    knob = {"lora": "rank", "dora": "rank", "vera": "vera_rank", "bottleneck-adapter": "adapter_width",
            "adalora": "adalora_target_r"}[method]
    v = getattr(cfg, knob)

    def count(k):
        from dataclasses import replace
        c = replace(cfg, **{knob: k})
        if method == "adalora":
            c = replace(c, adalora_init_r=k)  # matched on the final (target) budget
        return encoder_params(c, shapes)

    err = abs(count(v) - budget)
    assert err <= abs(count(v + 1) - budget) and (v == 1 or err <= abs(count(v - 1) - budget))
    if method == "lora":
        assert v == 8


@pytest.mark.parametrize("method", ["lora", "bottleneck-adapter"])
def test_adapters_start_as_identity(method):
    x, pts = torch.randn(1, 3, S, S), torch.rand(1, 2, 1, 2) * (S - 1)
    with torch.no_grad():
        ref = _decode(_base(image_size=S), x, pts)
        got = _decode(apply_method(_base(image_size=S), AdapterConfig(method=method), total_steps=1, seed=0), x, pts)
    torch.testing.assert_close(got, ref)


@pytest.mark.parametrize("method", ["lora", "vera", "bottleneck-adapter"])
def test_save_and_load_reproduce_outputs(method, tmp_path):
    cfg = AdapterConfig(method=method, rank=4, vera_rank=16, adapter_width=8)
    model = apply_method(_base(image_size=S), cfg, total_steps=1, seed=3)
    with torch.no_grad():  # move the trained parts away from their (identity) init
        for p in model.parameters():
            if p.requires_grad:
                p.add_(torch.randn_like(p) * 0.02)
    x, pts = torch.randn(1, 3, S, S), torch.rand(1, 3, 1, 2) * (S - 1)
    with torch.no_grad():
        ref = _decode(model.eval(), x, pts)
    save_adapted(model, cfg, tmp_path / "adapter")
    if method != "bottleneck-adapter":  # plain PEFT loads it onto a fresh base
        plain = PeftModel.from_pretrained(_base(image_size=S), str(tmp_path / "adapter")).eval()
        with torch.no_grad():
            torch.testing.assert_close(_decode(plain, x, pts), ref)
    loaded = load_adapted(_base(image_size=S), cfg, tmp_path / "adapter")
    with torch.no_grad():
        torch.testing.assert_close(_decode(loaded, x, pts), ref)
        assert not torch.allclose(_decode(_base(image_size=S).eval(), x, pts), ref)


def test_adalora_orth_reg_zero_for_orthonormal_factors_and_differentiable():
    model = apply_method(_base(), AdapterConfig(method="adalora", adalora_init_r=4, adalora_target_r=2),
                         total_steps=10, seed=0)
    reg = adalora_orth_reg(model)
    assert reg.item() > 0 and reg.requires_grad
    reg.backward()
    with torch.no_grad():
        for n, p in model.named_parameters():
            if "lora_A" in n:
                p.copy_(torch.linalg.qr(torch.randn(p.shape[1], p.shape[0]))[0].T)  # orthonormal rows
            elif "lora_B" in n:
                p.copy_(torch.linalg.qr(torch.randn(p.shape[0], p.shape[1]))[0])  # orthonormal columns
    assert adalora_orth_reg(model).item() < 1e-4


def test_vera_own_configuration_fits_the_width_and_a_wider_rank_is_refused(shapes):
    from backend.models.adapter_config import VERA_MAX_RANK
    from backend.models.adapters import vera_rank

    width = min(min(i, o) for blk in shapes for i, o in blk)
    assert vera_rank(AdapterConfig(method="vera"), shapes) == min(VERA_MAX_RANK, width)
    with pytest.raises(ConfigError, match="vera_rank"):
        vera_rank(AdapterConfig(method="vera", vera_rank=width + 1), shapes)
    with pytest.raises(ConfigError, match="own configuration"):  # a LoRA r 8 budget needs a rank above the width
        match_budget("vera", encoder_params(AdapterConfig(method="lora", rank=8), shapes), shapes)
    model = apply_method(_base(), AdapterConfig(method="vera"), total_steps=1, seed=0)
    assert trainable_breakdown(model)["encoder"] == encoder_params(AdapterConfig(method="vera"), shapes)


def test_legacy_sam_adapter_name_is_read_as_the_bottleneck_adapter():
    cfg = AdapterConfig.from_dict({"method": "sam-adapter", "adapter_width": 8})  # a saved run's adapter config
    assert cfg.method == "bottleneck-adapter" and cfg.to_dict()["method"] == "bottleneck-adapter"


def test_old_peft_is_refused_with_a_clear_error():
    from backend.errors import ModelError
    from backend.models.adapters import require_peft

    require_peft()  # the installed one is new enough
    with pytest.raises(ModelError, match="peft>=0.15"):
        require_peft("0.13.2")

"""Chen et al.'s SAM-Adapter (`sam-adapter-chen`): its high-pass input, its prompts, its exact parameter count, a
training step that leaves the frozen encoder alone, and a 2-step fine-tune on toy that reloads to the same weights."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from backend.errors import ConfigError
from backend.models.adapter_config import AdapterConfig
from backend.models.methods import get_method
from backend.models.methods.layers.sam_adapter_chen import (SAMAdapterPrompts, high_pass,
                                                            insert_sam_adapter_prompts, sam_adapter_chen_params)
from backend.training.checkpoint import load_checkpoint
from backend.training.data import load_frames, make_batch, prepare_frame
from backend.training.model import build_adapted, build_base
from backend.training.run import load_run
from backend.training.trainer import finetune, training_loss
from tests.backend.training.conftest import tiny_config

CHEN = AdapterConfig(method="sam-adapter-chen")
SIZE = 128  # sam-tiny run at a 128 px input (16 x 16 tokens): the tests' toy size


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def test_the_high_frequency_component_of_a_constant_image_is_zero_and_of_an_edge_is_not():
    const = torch.full((2, 3, 32, 32), 0.7)
    assert high_pass(const).abs().max() < 1e-5
    edge = torch.zeros(1, 3, 32, 32)
    edge[..., 16:] = 1.0
    hp = high_pass(edge)
    assert hp.shape == edge.shape and hp.min() >= 0
    assert hp[..., 14:18].mean() > 5 * hp[..., 6:10].mean()  # the energy sits at the step, not inside a flat half


def test_a_constant_image_is_prompted_by_its_patch_embedding_alone():
    torch.manual_seed(0)
    gen = SAMAdapterPrompts(dim=64, blocks=3, patch=8, scale=16)
    pe = torch.randn(2, 4, 4, 64)
    const = torch.full((2, 3, 32, 32), -0.3)
    f = gen.features(const, pe)
    # the high-pass image is zero, so the handcrafted branch adds only its conv bias
    assert torch.allclose(f, gen.embedding_tune(pe) + gen.handcrafted.bias, atol=1e-5)
    prompts = gen(const, pe)
    assert len(prompts) == 3 and all(p.shape == (2, 4, 4, 64) for p in prompts)
    mlp0 = gen.block_mlps[0]
    assert torch.allclose(prompts[0], gen.shared_up(mlp0(gen.embedding_tune(pe) + gen.handcrafted.bias)), atol=1e-5)
    textured = const + 0.5 * torch.randn_like(const)
    assert not torch.allclose(gen.features(textured, pe), f, atol=1e-3)  # a texture moves the prompt


@pytest.mark.parametrize("dim, blocks, patch, scale", [(64, 3, 8, 16), (128, 12, 8, 32), (768, 12, 16, 32)])
def test_parameter_count_formula_is_exact(dim, blocks, patch, scale):
    gen = SAMAdapterPrompts(dim=dim, blocks=blocks, patch=patch, scale=scale)
    d = dim // scale
    n = sum(p.numel() for p in gen.parameters())
    assert n == sam_adapter_chen_params(dim, blocks, patch, scale) == \
        2 * dim * d + dim + 2 * d + 3 * patch * patch * d + blocks * (d * d + d)
    cfg = AdapterConfig(method="sam-adapter-chen", sam_adapter_scale=scale)
    assert get_method("sam-adapter-chen").params(cfg, dim=dim, blocks=blocks, patch=patch) == n


def test_prompts_enter_every_block_and_vanish_with_a_zero_up_projection():
    base = build_base("sam-tiny", "random", image_size=SIZE)
    ref = build_base("sam-tiny", "random", image_size=SIZE)  # the same seeded weights
    x = torch.randn(1, 3, SIZE, SIZE)
    gen = insert_sam_adapter_prompts(base, 32)
    with torch.no_grad():
        assert not torch.allclose(base.vision_encoder(x)[0], ref.vision_encoder(x)[0], atol=1e-4)
        torch.nn.init.zeros_(gen.shared_up.weight)
        torch.nn.init.zeros_(gen.shared_up.bias)
        assert torch.allclose(base.vision_encoder(x)[0], ref.vision_encoder(x)[0], atol=1e-5)
    assert gen.current is None  # the prompts are dropped once the last block ran
    with pytest.raises(Exception, match="already has SAM-Adapter"):
        insert_sam_adapter_prompts(base, 32)


def test_a_training_step_moves_the_prompts_and_decoder_never_the_frozen_encoder(tmp_path):
    cfg = tiny_config(tmp_path, adapter=CHEN, image_size=SIZE)
    model = build_adapted(cfg, total_steps=1)
    dims = model.sam.config.vision_config
    trainable = model.trainable()
    assert trainable["encoder"] == get_method("sam-adapter-chen").params(
        CHEN, dim=dims.hidden_size, blocks=dims.num_hidden_layers, patch=dims.patch_size)
    named = dict(model.named_parameters())
    before = {k: v.detach().clone() for k, v in named.items()}
    frames = [prepare_frame(f, model.image_size) for f in load_frames("toy:2", split="train")]
    rng = np.random.default_rng(0)
    loss, _ = training_loss(model, make_batch(frames, cfg.prompts, rng), cfg, rng)
    loss.backward()
    torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-3).step()
    changed = {k for k, v in named.items() if not torch.equal(v.detach(), before[k])}
    assert {k for k in changed if "sam_adapter_prompts" in k} == {k for k in named if "sam_adapter_prompts" in k}
    assert any("mask_decoder" in k for k in changed)
    assert not any("vision_encoder" in k for k in changed)  # the encoder is frozen


@pytest.mark.slow
def test_two_steps_on_toy_save_and_reload_the_same_weights(tmp_path):
    cfg = tiny_config(tmp_path, run_name="chen", steps=2, image_size=SIZE,
                      adapter=AdapterConfig(method="sam-adapter-chen", sam_adapter_scale=16))
    res = finetune(cfg, evaluate_at_end=False)
    assert res.completed and res.steps_done == 2 and res.trainable["encoder"] > 0
    ck = load_checkpoint(res.run_dir / "checkpoint.pt")["model"]
    saved = load_file(str(res.run_dir / "adapter" / "sam_adapter_chen.safetensors"))
    model = load_run(res.run_dir)
    assert model.config.adapter.sam_adapter_scale == 16
    state = model.sam.sam_adapter_prompts.state_dict()
    assert state.keys() == saved.keys()
    for k, v in state.items():
        assert torch.equal(v, saved[k]) and torch.equal(v, ck[f"sam.sam_adapter_prompts.{k}"])
    x = torch.randn(1, 3, SIZE, SIZE)
    with torch.no_grad():
        again = load_run(res.run_dir)
        assert torch.equal(model.embed(x), again.embed(x))


def test_its_config_knob_is_validated_and_left_out_of_json_at_its_default(tmp_path):
    with pytest.raises(ConfigError, match="sam_adapter_scale"):
        AdapterConfig(method="sam-adapter-chen", sam_adapter_scale=0)
    assert "sam_adapter_scale" not in CHEN.to_dict()  # other methods' saved configs keep their exact JSON
    c = AdapterConfig(method="sam-adapter-chen", sam_adapter_scale=8)
    assert AdapterConfig.from_dict(c.to_dict()) == c
    with pytest.raises(ConfigError, match="leaves no width"):
        wide = AdapterConfig(method="sam-adapter-chen", sam_adapter_scale=4096)
        build_adapted(tiny_config(tmp_path, image_size=SIZE, adapter=wide), total_steps=1)

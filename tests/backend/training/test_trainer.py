"""The training loop: schedule, what trains, exact resume, AdaLoRA's allocation, refusing a foreign checkpoint."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from backend.errors import ConfigError
from backend.training.config import AdapterConfig
from backend.training.data import load_frames, make_batch, prepare_frame
from backend.training.model import build_adapted
from backend.training.run import read_log
from backend.training.schedule import lr_at
from backend.training.trainer import finetune, training_loss
from tests.backend.training.conftest import tiny_config


def test_lr_schedule_warmup_then_cosine_to_floor():
    kw = dict(lr=1e-4, warmup=10, total=110, min_lr_ratio=0.1)
    assert lr_at(0, **kw) == pytest.approx(1e-5) and lr_at(9, **kw) == pytest.approx(1e-4)
    assert lr_at(60, **kw) == pytest.approx(1e-4 * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * 0.5))))
    assert lr_at(110, **kw) == pytest.approx(1e-5)
    vals = [lr_at(s, **kw) for s in range(10, 111)]
    assert all(a >= b for a, b in zip(vals, vals[1:]))


def test_one_step_trains_adapter_and_decoder_copy_not_the_base(tmp_path):
    cfg = tiny_config(tmp_path, adapter=AdapterConfig(method="lora", rank=4))
    model = build_adapted(cfg, total_steps=1)
    named = dict(model.named_parameters())
    before = {k: v.detach().clone() for k, v in named.items()}
    frames = [prepare_frame(f, model.image_size) for f in load_frames("toy:2", split="train")]
    rng = np.random.default_rng(0)
    loss, stats = training_loss(model, make_batch(frames, cfg.prompts, rng), cfg, rng)
    assert loss.requires_grad and np.isfinite(stats["loss"])
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-3)
    loss.backward()
    opt.step()
    changed = {k for k, v in named.items() if not torch.equal(v.detach(), before[k])}
    assert any("lora_B" in k for k in changed) and any("lora_A" in k for k in changed)
    assert any("modules_to_save" in k for k in changed)
    assert not any(k.endswith("attn.qkv.base_layer.weight") or "original_module" in k for k in changed)


def test_resume_is_identical_to_an_uninterrupted_run(tmp_path):
    kw = dict(run_name="r", steps=4, adapter=AdapterConfig(method="lora", rank=4), ckpt_every=100)
    straight = finetune(tiny_config(tmp_path / "a", **kw), evaluate_at_end=False)
    cfg_b = tiny_config(tmp_path / "b", **kw)
    stopped = finetune(cfg_b, progress=lambda ev: ev.step < 2, evaluate_at_end=False)
    assert not stopped.completed and stopped.steps_done == 2
    assert not (stopped.run_dir / "adapter").exists()
    resumed = finetune(cfg_b, evaluate_at_end=False)
    assert resumed.completed and resumed.steps_done == 4
    wa = load_file(str(straight.run_dir / "adapter" / "adapter_model.safetensors"))
    wb = load_file(str(resumed.run_dir / "adapter" / "adapter_model.safetensors"))
    assert wa.keys() == wb.keys()
    for k in wa:
        assert torch.equal(wa[k], wb[k]), k
    ca = torch.load(straight.run_dir / "checkpoint.pt", weights_only=True)
    cb = torch.load(resumed.run_dir / "checkpoint.pt", weights_only=True)
    for sa, sb in zip(ca["optimizer"]["state"].values(), cb["optimizer"]["state"].values()):
        assert torch.equal(sa["exp_avg_sq"], sb["exp_avg_sq"])
    assert [r["step"] for r in read_log(type("P", (), {"log": resumed.run_dir / "train_log.jsonl"})())] == [1, 2, 3, 4]
    assert straight.final_loss == pytest.approx(resumed.final_loss)


def test_progress_reports_steps_lr_and_eta(tmp_path):
    events = []
    finetune(tiny_config(tmp_path, steps=2), progress=events.append, evaluate_at_end=False)
    train = [e for e in events if e.phase == "train"]
    assert [e.step for e in train] == [1, 2] and all(e.total == 2 for e in train)
    assert all(e.eta_s is not None and e.lr > 0 and np.isfinite(e.loss) for e in train)
    assert events[-1].phase == "done"


def test_adalora_adds_orth_reg_and_allocates(tmp_path):
    cfg = tiny_config(tmp_path, steps=3, adapter=AdapterConfig(method="adalora", adalora_init_r=4, adalora_target_r=2))
    res = finetune(cfg, evaluate_at_end=False)
    assert res.completed
    log = read_log(type("P", (), {"log": res.run_dir / "train_log.jsonl"})())
    assert all(r["orth_reg"] > 0 for r in log)
    assert (res.run_dir / "adapter" / "adapter_config.json").exists()


def test_an_adalora_run_with_pruned_ranks_loads_back_exactly_and_quietly(tmp_path):
    """AdaLoRA prunes ranks during training; the saved run loads with those ranks and scores as the trained model
    did, without PEFT's warning about its rank_pattern keys."""
    import warnings

    from backend.training.evaluator import evaluate
    from backend.training.run import load_run

    cfg = tiny_config(tmp_path, steps=10, image_size=128,
                      adapter=AdapterConfig(method="adalora", adalora_init_r=4, adalora_target_r=2))
    res = finetune(cfg)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        model = load_run(res.run_dir)
    ranks = [v.shape[0] for k, v in model.sam.state_dict().items() if "lora_E" in k]
    assert ranks and min(ranks) < 4 and sum(ranks) < 4 * len(ranks)  # the budget schedule pruned some ranks
    got = evaluate(model, cfg.dataset, split=cfg.val_split, max_frames=cfg.max_val_frames).to_dict()
    assert got["datasets"]["toy:4"]["point"] == res.metrics["eval"]["datasets"]["toy:4"]["point"]


def test_a_different_config_in_the_same_run_folder_is_refused(tmp_path):
    finetune(tiny_config(tmp_path, run_name="x", steps=1), evaluate_at_end=False)
    with pytest.raises(ConfigError, match=r"different config \(steps: 1 -> 2\)"):  # the message names the field
        finetune(tiny_config(tmp_path, run_name="x", steps=2), evaluate_at_end=False)


def test_a_checkpoint_of_other_base_weights_is_not_resumed(tmp_path):
    from backend.errors import ConfigError
    from backend.models.embedded import save_embedded
    from backend.models.registry import build_model

    torch.manual_seed(0)
    save_embedded(build_model("sam-tiny"), {"model": "sam-tiny", "step": 1}, root=tmp_path / "w")
    weights = str(tmp_path / "w" / "sam-tiny.safetensors")
    cfg = tiny_config(tmp_path / "ws", run_name="r", steps=4, weights=weights,
                      adapter=AdapterConfig(method="lora", rank=4))
    stopped = finetune(cfg, progress=lambda ev: ev.step < 1, evaluate_at_end=False)
    assert stopped.steps_done == 1
    torch.manual_seed(1)
    save_embedded(build_model("sam-tiny"), {"model": "sam-tiny", "step": 2}, root=tmp_path / "w")  # same path, new weights
    with pytest.raises(ConfigError, match="other base weights"):
        finetune(cfg, evaluate_at_end=False)


def test_a_decoder_lr_trains_the_decoder_in_its_own_group():
    from backend.training.trainer import _optimizer

    cfg = tiny_config("/tmp/unused", adapter=AdapterConfig(method="lora", rank=2), lr=1e-3, decoder_lr=2e-4)
    model = build_adapted(cfg, total_steps=1)
    opt = _optimizer(model, cfg)
    assert len(opt.param_groups) == 2
    adapter, decoder = opt.param_groups
    assert decoder["lr_scale"] == pytest.approx(0.2) and adapter["lr_scale"] == 1.0
    names = {id(p): n for n, p in model.named_parameters()}
    assert all("mask_decoder" in names[id(p)] for p in decoder["params"])
    assert all("lora_" in names[id(p)] for p in adapter["params"])  # LoRA trains only its factors besides
    one = _optimizer(model, tiny_config("/tmp/unused", adapter=AdapterConfig(method="lora", rank=2)))
    assert len(one.param_groups) == 1  # no decoder_lr: every weight at lr, as before

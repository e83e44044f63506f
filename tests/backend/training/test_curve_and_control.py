"""The study's pieces in the trainer: a learning curve at chosen steps (resumable, never evaluated twice) and the
decoder-only positive control (encoder frozen, the same decoder training as every other method)."""

from __future__ import annotations

import pytest
import torch

from backend.errors import ConfigError
from backend.models.adapters import encoder_params, load_adapted, module_shapes
from backend.training.config import AdapterConfig
from backend.training.model import build_base
from backend.training.run import read_curve, run_paths
from backend.training.trainer import finetune
from tests.backend.training.conftest import tiny_config


def test_learning_curve_points_are_written_once_and_survive_a_resume(tmp_path):
    kw = dict(steps=4, eval_at=(2, 4), min_lr_ratio=1.0, adapter=AdapterConfig(method="lora", rank=4))
    whole = finetune(tiny_config(tmp_path / "a", run_name="c", **kw))
    curve = read_curve(run_paths(whole.config))
    assert [p["step"] for p in curve] == [2, 4]
    assert curve[1]["eval"]["overall"]["point"]["miou"] == pytest.approx(whole.metrics["eval"]["overall"]["point"]["miou"])
    stops = iter([True, True, False])  # stop after step 3 (the third progress call returns False)
    cut = tiny_config(tmp_path / "b", run_name="c", **kw)
    assert not finetune(cut, progress=lambda ev: next(stops, True)).completed
    assert [p["step"] for p in read_curve(run_paths(cut))] == [2]
    done = finetune(cut)
    again = read_curve(run_paths(cut))
    assert [p["step"] for p in again] == [2, 4] and done.completed
    for a, b in zip(curve, again):  # exact resume: the same scores as the uninterrupted run
        assert a["eval"]["overall"]["point"]["miou"] == pytest.approx(b["eval"]["overall"]["point"]["miou"], abs=1e-9)
    with pytest.raises(ConfigError, match="eval_at"):
        tiny_config(tmp_path, eval_at=(4, 2))


def test_decoder_only_trains_the_decoder_and_nothing_in_the_encoder(tmp_path):
    # at sam-tiny's own 384 px input (the other trainer tests run at 128 px): the native path trains too
    cfg = tiny_config(tmp_path, run_name="d", steps=2, lr=1e-3, adapter=AdapterConfig(method="decoder-only"),
                      image_size=None)
    base = build_base(cfg.model, cfg.weights, base_seed=cfg.base_seed)
    res = finetune(cfg)
    assert res.trainable["encoder"] == 0 and res.trainable["decoder"] > 0
    assert encoder_params(cfg.adapter, module_shapes(base)) == 0
    loaded = load_adapted(base, cfg.adapter, run_paths(cfg).adapter)
    fresh = build_base(cfg.model, cfg.weights, base_seed=cfg.base_seed)
    enc = {k: v for k, v in loaded.state_dict().items() if "vision_encoder" in k}
    assert all(torch.equal(v, fresh.state_dict()[k]) for k, v in enc.items())
    dec_changed = [k for k, v in loaded.mask_decoder.state_dict().items()
                   if not torch.equal(v, fresh.mask_decoder.state_dict()[k])]
    assert dec_changed

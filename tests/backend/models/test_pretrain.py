"""sam-tiny pretraining: the loss reaches every part of the model, runs resume, shipped weights are written."""

import numpy as np
import pytest
import torch

from backend.models.embedded import embedded_metrics, weights_path
from backend.models.pretrain import (PretrainConfig, farthest_interior_point, make_sample, pretrain,
                                     training_loss)
from backend.models.registry import build_model


def test_config_json_round_trip_and_validation():
    cfg = PretrainConfig(steps=7, lr=1e-3)
    assert PretrainConfig.from_json(cfg.to_json()) == cfg
    with pytest.raises(ValueError, match="prompts_per_image"):
        PretrainConfig(prompts_per_image=3)


def test_loss_gradient_reaches_encoder_stem_and_decoder():
    torch.manual_seed(0)
    model = build_model("sam-tiny").train()
    rng = np.random.default_rng(0)
    samples = [make_sample(rng, 128, 4, 0.5) for _ in range(2)]
    batch = {k: torch.stack([s[k] for s in samples]) for k in samples[0]}
    loss, stats = training_loss(model, batch, PretrainConfig(batch_images=2, prompts_per_image=4,
                                                             correction_prob=1.0), rng)
    loss.backward()
    for name in ("vision_encoder.patch_embed.projection.0.weight", "vision_encoder.layers.0.attn.qkv.weight",
                 "vision_encoder.layers.11.mlp.lin2.weight", "mask_decoder.iou_prediction_head.proj_out.weight"):
        g = dict(model.named_parameters())[name].grad
        assert g is not None and float(g.abs().sum()) > 0, name
    assert {"loss_points", "loss_boxes", "loss_correction"} <= set(stats)


def test_samples_hold_prompts_inside_their_masks():
    s = make_sample(np.random.default_rng(3), 128, 6, 1.0, deterministic=True)
    for m, p, b, v in zip(s["masks"], s["points"], s["boxes"], s["valid"]):
        if not v:
            continue
        x, y = p.long().tolist()
        assert m[y, x]
        ys, xs = np.nonzero(m.numpy())
        assert b.tolist() == [xs.min(), ys.min(), xs.max(), ys.max()]
    m = np.zeros((9, 9), bool)
    m[1:8, 1:8] = True  # 7x7 square: the unique farthest pixel is its centre
    assert farthest_interior_point(m).tolist() == [4, 4]


@pytest.mark.slow
def test_pretrain_writes_weights_and_resumes(tmp_path):
    cfg = PretrainConfig(batch_images=1, prompts_per_image=2, eval_every=2, ckpt_every=1, eval_images=2,
                         steps=100, warmup=2)
    out = pretrain(cfg, workspace=tmp_path / "ws", max_steps=2, progress=False, weights_root=tmp_path / "w")
    assert out["step"] == 2
    card = embedded_metrics(root=tmp_path / "w")
    assert card["step"] == 2 and 0 <= card["metrics"]["point_miou"] <= 1
    assert weights_path(root=tmp_path / "w").exists()
    assert (tmp_path / "ws" / "pretrain" / "sam-tiny" / "checkpoint.pt").exists()
    again = pretrain(cfg, workspace=tmp_path / "ws", max_steps=1, progress=False, weights_root=tmp_path / "w")
    assert again["step"] == 3  # resumed from the local checkpoint, not from 0

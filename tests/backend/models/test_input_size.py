"""Running a SAM at another input size: the grid tensors are interpolated, a run records its size, and every way of
loading the run builds its base at that size (or refuses to mix sizes)."""

from __future__ import annotations

import pytest
import torch

from backend.errors import CheckpointError, ModelError
from backend.models.identity import base_identity
from backend.models.loading import attach_run, load_model
from backend.models.registry import build_model
from backend.models.resize import at_input_size
from backend.training.config import AdapterConfig
from backend.training.run import load_run
from backend.training.trainer import finetune
from tests.backend.training.conftest import tiny_config


def test_at_input_size_interpolates_the_grid_and_keeps_every_other_weight():
    torch.manual_seed(0)
    m = build_model("sam-tiny")
    small = at_input_size(m, 128)
    assert small.config.vision_config.image_size == 128 and small.repsam_spec.image_size == 128
    assert tuple(small.vision_encoder.pos_embed.shape) == (1, 16, 16, 128)
    assert torch.equal(small.mask_decoder.iou_prediction_head.proj_out.weight,
                       m.mask_decoder.iou_prediction_head.proj_out.weight)
    with torch.no_grad():
        emb = small.get_image_embeddings(torch.zeros(1, 3, 128, 128))
    assert tuple(emb.shape[-2:]) == (16, 16)
    assert at_input_size(m, 384) is m and m.config.vision_config.image_size == 384  # unchanged original
    with pytest.raises(CheckpointError, match="multiple of the patch size"):
        at_input_size(m, 130)


def test_a_run_at_a_smaller_input_is_loaded_at_its_size(tmp_path):
    cfg = tiny_config(tmp_path, adapter=AdapterConfig(method="lora", rank=2), image_size=128, steps=1)
    res = finetune(cfg, threads=1, evaluate_at_end=False)
    assert base_identity(cfg.model, cfg.weights, cfg.image_size).endswith("@128px")
    assert base_identity(cfg.model, cfg.weights, 384) == base_identity(cfg.model, cfg.weights)
    assert load_run(res.run_dir).image_size == 128
    handle = load_model(res.run_dir)  # the studio's path: base built at the run's size, adapter attached
    assert handle.image_size == 128 and handle.model_id.endswith("@128px")
    native = load_model(f"random:{cfg.model}", seed=cfg.base_seed)
    with pytest.raises(ModelError, match="128 px input"):
        attach_run(native, res.run_dir)

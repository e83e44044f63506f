"""Run folders: their files, plain-PEFT loading, load_run and attaching a run to the predictor's model."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from peft import PeftModel
from safetensors.torch import load_file

from backend.errors import CheckpointError
from backend.models.depth_fusion import DepthFusion, depth_input
from backend.models.preprocess import prepare_image
from backend.models.registry import build_model, model_spec
from backend.training.data import toy_frame
from backend.training.run import attach_run, load_run


def _frame_inputs(S: int | None = None):
    S = S or model_spec("sam-tiny").image_size
    f = toy_frame(5)
    img, _ = prepare_image(f.rgb, S)
    return f, img[None], depth_input(f.depth, S)[None]


def test_run_folder_contents(depth_run):
    root = depth_run.run_dir
    for name in ("config.json", "adapter/adapter_config.json", "adapter/adapter_model.safetensors",
                 "depth_head.safetensors", "metrics.json", "train_log.jsonl", "checkpoint.pt"):
        assert (root / name).exists(), name
    metrics = json.loads((root / "metrics.json").read_text())
    assert metrics["trainable"] == depth_run.trainable and metrics["trainable"]["depth"] > 0
    assert 0 <= metrics["eval"]["overall"]["point"]["miou"] <= 1
    assert len((root / "train_log.jsonl").read_text().splitlines()) == depth_run.steps_done


def test_plain_peft_and_load_run_agree_and_hold_the_trained_weights(depth_run):
    _, img, d = _frame_inputs()
    pts = torch.tensor([[[[40.0, 30.0]], [[80.0, 50.0]]]])
    lab = torch.ones(1, 2, 1, dtype=torch.long)
    model = load_run(depth_run.run_dir)
    ck = torch.load(depth_run.run_dir / "checkpoint.pt", weights_only=True)["model"]
    own = dict(model.named_parameters())
    for k, v in ck.items():  # the loaded model holds exactly the weights training ended with
        assert torch.equal(own[k].detach(), v), k
    torch.manual_seed(0)
    plain = PeftModel.from_pretrained(build_model("sam-tiny"), str(depth_run.run_dir / "adapter")).eval()
    fusion = DepthFusion(128, width=8)
    fusion.load_state_dict(load_file(str(depth_run.run_dir / "depth_head.safetensors")))
    with torch.no_grad():
        emb = fusion(plain.base_model.model.vision_encoder(img)[0], d)
        ref = plain(image_embeddings=emb, input_points=pts, input_labels=lab, multimask_output=True).pred_masks
        got, _ = model.decode(model.embed(img, d), points=pts, labels=lab, multimask=True)
    torch.testing.assert_close(got, ref)


def test_attach_run_to_the_predictors_model(depth_run):
    from backend.models.loading import random_model
    from backend.models.predictor import SamPredictor
    from backend.models.prompt import Prompt

    frame, img, d = _frame_inputs()
    handle = random_model("sam-tiny", seed=0)
    name = attach_run(handle, depth_run.run_dir)
    pred = SamPredictor(handle, adapter=name, embedding_transform=name)
    pred.set_image(frame)
    out = pred.predict(Prompt(points=np.array([[30.0, 20.0]]), labels=np.array([1])), multimask=False)
    model = load_run(depth_run.run_dir)
    with torch.no_grad():
        emb = model.embed(img, d)
    torch.testing.assert_close(pred.image_embedding.float(), emb, atol=1e-5, rtol=1e-4)
    assert out.masks.shape == (1, frame.height, frame.width)
    with pytest.raises(Exception, match="trained on"):
        attach_run(random_model("sam-tiny", seed=1), depth_run.run_dir)


def test_load_run_errors(tmp_path, depth_run):
    with pytest.raises(CheckpointError, match="not a run folder"):
        load_run(tmp_path)


def test_load_model_accepts_a_run_folder_with_its_depth_head_active(depth_run):
    from backend.models.loading import load_model
    from backend.models.predictor import SamPredictor

    frame, img, d = _frame_inputs()
    handle = load_model(depth_run.run_dir)
    assert handle.active_adapter == depth_run.run_dir.name == handle.active_fusion
    pred = SamPredictor(handle)  # defaults: the run's adapter and its fusion head
    pred.set_image(frame)
    model = load_run(depth_run.run_dir)
    with torch.no_grad():
        emb = model.embed(img, d)
    torch.testing.assert_close(pred.image_embedding.float(), emb, atol=1e-5, rtol=1e-4)

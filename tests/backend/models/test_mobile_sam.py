"""MobileSAM: the official checkpoint layout -> MobileSamModel (TinyViT encoder, BatchNorms folded), and parity with
MobileSAM's own code (`mobilesam-mirror`, the published build_sam_vit_t size, random weights) through the key
conversion, load_model(.pt) and the predictor."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from backend.errors import CheckpointError
from backend.models.loading import list_models, load_model
from backend.models.mobile_sam import MobileSamModel
from backend.models.mobile_sam_convert import (convert_mobile_sam_state_dict, is_mobile_sam_layout,
                                               mobile_sam_architecture)
from backend.models.predictor import SamPredictor
from backend.models.preprocess import prepare_image, to_input_coords
from backend.models.prompt import Prompt
from backend.models.registry import MODELS, build_model
from tests.backend.models.mobile_sam_builders import build_official_mobile_sam, official_decode, official_predict

H, W = 180, 240
TOL = 1e-4


@pytest.fixture(scope="module")
def official():
    torch.set_num_threads(1)
    return build_official_mobile_sam(seed=0)


@pytest.fixture(scope="module")
def pt(tmp_path_factory, official):
    path = tmp_path_factory.mktemp("mobile_sam") / "mobile_sam.pt"
    torch.save(official.state_dict(), path)  # the release format: a plain state dict
    return path


@pytest.fixture(scope="module")
def image():
    rng = np.random.default_rng(0)
    img = (rng.random((H, W, 3)) * 255).astype(np.uint8)
    img[40:120, 60:160] = (200, 30, 30)
    return img


@pytest.fixture(scope="module")
def pair(official, pt, image):
    """Our predictor on the loaded .pt with the image set, MobileSAM's embedding of the same model input, and
    the input geometry."""
    pred = SamPredictor(load_model(pt))
    pred.set_image(image)
    pixels, geo = prepare_image(image, 1024)
    with torch.no_grad():
        emb = official.image_encoder(pixels[None])
    return pred, emb, pixels, geo


def _iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a & b).sum((-2, -1)) / np.maximum((a | b).sum((-2, -1)), 1)


def test_converted_keys_and_shapes_match_mobilesammodel_exactly(official):
    state = convert_mobile_sam_state_dict(official.state_dict())
    assert is_mobile_sam_layout(official.state_dict()) and is_mobile_sam_layout(state)
    arch = mobile_sam_architecture(state)
    assert arch.registry_name == "mobile-sam" and arch.spec == MODELS["mobile-sam"]
    own = build_model("mobile-sam").state_dict()
    assert {k: tuple(v.shape) for k, v in state.items()} == {k: tuple(v.shape) for k, v in own.items()}
    assert not any("norm_head" in k or k.startswith("vision_encoder.head") or ".bn." in k for k in state)
    # 10 attention blocks, numbered across the 3 attention stages (2 + 6 + 2)
    assert "vision_encoder.backbone.blocks.9.attn.qkv.weight" in state
    assert torch.equal(state["vision_encoder.backbone.blocks.2.attn.qkv.weight"],
                       official.state_dict()["image_encoder.layers.2.blocks.0.attn.qkv.weight"])


def test_a_folded_conv_equals_the_reference_conv_and_batchnorm(official):
    ref = official.image_encoder.layers[0].blocks[1].conv2  # Conv2d_BN, depthwise 3x3, eval-mode BatchNorm
    state = convert_mobile_sam_state_dict(official.state_dict())
    conv = build_model("mobile-sam").vision_encoder.backbone.conv_blocks[1].conv2
    conv.load_state_dict({"weight": state["vision_encoder.backbone.conv_blocks.1.conv2.weight"],
                          "bias": state["vision_encoder.backbone.conv_blocks.1.conv2.bias"]})
    x = torch.randn(2, conv.in_channels, 9, 9, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        a, b = ref(x), conv(x)
    assert float(ref.bn.running_mean.abs().max()) > 0.01  # the statistics are not the identity's
    torch.testing.assert_close(b, a, atol=1e-5, rtol=1e-5)


def test_image_embedding_matches_the_reference_encoder(pair):
    pred, emb, pixels, _ = pair
    model: MobileSamModel = pred.model.base
    with torch.no_grad():
        ours = model.get_image_embeddings(pixels[None])
    assert ours.shape == emb.shape == (1, 256, 64, 64) and float(emb.std()) > 0.1
    torch.testing.assert_close(ours, emb, atol=TOL, rtol=0)


@pytest.mark.parametrize("multimask", [True, False])
@pytest.mark.parametrize("kind", ["points", "box", "box+points", "points+mask"])
def test_masks_match_mobile_sam_through_the_predictor(official, pair, kind, multimask):
    pred, emb, _, geo = pair
    pts, labels = np.array([[100.0, 80.0], [30.0, 150.0]], np.float32), np.array([1, 0])
    box = np.array([50.0, 30.0, 170.0, 130.0], np.float32)
    use_pts, use_box = "points" in kind, "box" in kind
    mask = None
    if "mask" in kind:
        mask = pred.predict(Prompt(points=pts[:1], labels=labels[:1]), multimask=False).low_res_logits[0]
    got = pred.predict(Prompt(**(dict(points=pts, labels=labels) if use_pts else {}), box=box if use_box else None,
                              mask_input=mask), multimask=multimask)
    ref_masks, iou, low = official_predict(official, emb, geo, points=pts if use_pts else None, labels=labels,
                                           box=box if use_box else None, mask=mask, multimask=multimask)
    k = 3 if multimask else 1
    assert got.masks.shape == ref_masks.shape == (k, H, W)
    assert 0.005 < got.masks.mean() < 0.995  # a mask with an edge, not an empty or full one
    assert _iou(got.masks, ref_masks).min() >= 0.997
    np.testing.assert_allclose(got.low_res_logits, low, atol=TOL)
    np.testing.assert_allclose(got.scores, iou, atol=TOL)


def test_official_decode_agrees_with_the_predictor_path(official, pair):
    """The builders' one-call decode (MobileSAM's predict_torch) from pixels gives the predictor's logits."""
    pred, _, pixels, geo = pair
    p = np.array([[120.0, 70.0]], np.float32)
    got = pred.predict(Prompt(points=p, labels=np.array([1])), multimask=True)
    with torch.no_grad():
        low, _ = official_decode(official, pixels[None], points=torch.as_tensor(to_input_coords(p, geo))[None],
                                 labels=torch.tensor([[1]]))
    np.testing.assert_allclose(got.low_res_logits, low[0].numpy(), atol=TOL)


def test_mobile_sam_is_listed_and_needs_local_weights(tmp_path, pt):
    listed = {m["name"]: m for m in list_models(weights_dir=tmp_path)}
    assert listed["mobile-sam"]["available"] is False and "mobile_sam.pt" in listed["mobile-sam"]["description"]
    assert listed["random:mobile-sam"]["label"] == "mobile-sam [random init, not pretrained]"
    with pytest.raises(CheckpointError, match="mobile_sam"):
        load_model("mobile-sam", weights_dir=tmp_path)
    (tmp_path / "mobile_sam.pt").symlink_to(pt)
    found = load_model("mobile-sam", weights_dir=tmp_path)
    assert found.info.name == "mobile-sam" and found.info.kind == "real" and found.spec.family == "mobile-sam"


def test_broken_mobile_sam_checkpoints_are_refused_with_a_reason(official, tmp_path):
    state = dict(official.state_dict())
    del state["image_encoder.layers.0.blocks.0.conv2.bn.running_var"]
    with pytest.raises(CheckpointError, match="running_var"):
        convert_mobile_sam_state_dict(state)
    good = convert_mobile_sam_state_dict(official.state_dict())
    with pytest.raises(CheckpointError, match="no tensor"):
        mobile_sam_architecture({k: v for k, v in good.items() if "neck.conv1" not in k})
    with pytest.raises(CheckpointError, match="not a MobileSAM"):
        convert_mobile_sam_state_dict({"image_encoder.blocks.0.x": torch.zeros(1)})
    odd = dict(official.state_dict())
    odd["image_encoder.layers.1.blocks.0.extra"] = torch.zeros(1)
    path = tmp_path / "mobile_sam_odd.pt"
    torch.save(odd, path)
    with pytest.raises(CheckpointError, match="missing|unexpected"):
        load_model(path)


def test_the_toy_size_round_trips_through_our_layout(tmp_path):
    """A random mobile-sam-toy saved in our layout (safetensors) loads as the same size with the same weights."""
    from safetensors.torch import save_file

    handle = load_model("random:mobile-sam-toy", seed=3)
    state = {k: v.clone().contiguous() for k, v in handle.base.state_dict().items()}
    save_file(state, tmp_path / "mobile-sam-toy.safetensors")
    again = load_model(tmp_path / "mobile-sam-toy.safetensors")
    assert again.info.size == "mobile-sam-toy" and again.image_size == 256 and again.embedding_grid == 16
    x = torch.randn(1, 3, 256, 256, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(again.base.get_image_embeddings(x), handle.base.get_image_embeddings(x))

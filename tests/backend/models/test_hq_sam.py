"""HQ-SAM: the official checkpoint layout -> transformers SamHQModel, and parity with SysCV's own code on random
weights, through the key conversion, load_model (.pth and HF directory) and the predictor."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from backend.errors import CheckpointError, ModelError
from backend.models.hq_model import HQSamModel
from backend.models.hq_sam import convert_hq_state_dict, hq_architecture, is_hq_layout
from backend.models.loading import list_models, load_model
from backend.models.meta_convert import infer_architecture
from backend.models.predictor import SamPredictor
from backend.models.preprocess import prepare_image, to_input_boxes, to_input_coords
from backend.models.prompt import Prompt
from backend.models.registry import MODELS, build_model
from tests.backend.models.hq_builders import TINY_HQ, build_official_hq, official_decode
from tests.backend.models.sam_builders import make_frame


@pytest.fixture(scope="module")
def official():
    torch.set_num_threads(1)
    return build_official_hq(**TINY_HQ)


@pytest.fixture(scope="module")
def pth(tmp_path_factory, official):
    path = tmp_path_factory.mktemp("hq") / "sam_hq_vit_tiny_test.pth"
    torch.save(official.state_dict(), path)
    return path


def _converted(official) -> HQSamModel:
    state = convert_hq_state_dict(official.state_dict())
    model = HQSamModel(hq_architecture(state).config).eval()
    model.load_state_dict(state, strict=True)
    return model


def test_converted_keys_and_shapes_match_samhqmodel_exactly(official):
    state = convert_hq_state_dict(official.state_dict())
    assert is_hq_layout(official.state_dict()) and is_hq_layout(state)
    arch = hq_architecture(state)
    own = HQSamModel(arch.config).state_dict()
    assert {k: tuple(v.shape) for k, v in state.items()} == {k: tuple(v.shape) for k, v in own.items()}
    assert arch.spec.family == "sam-hq" and arch.registry_name is None
    assert arch.config.mask_decoder_config.vit_dim == TINY_HQ["embed"]


@pytest.mark.parametrize("hq_only", [False, True])
@pytest.mark.parametrize("multimask", [True, False])
@pytest.mark.parametrize("kind", ["points", "box", "points+mask"])
def test_masks_and_scores_match_the_official_decoder(official, kind, multimask, hq_only):
    model = _converted(official)
    g = torch.Generator().manual_seed(5)
    x = torch.randn(1, 3, TINY_HQ["image"], TINY_HQ["image"], generator=g)
    pts, labels = torch.tensor([[[20.0, 30.0], [90.0, 64.5]]]), torch.tensor([[1, 0]])
    box = torch.tensor([[10.0, 12.0, 100.0, 90.0]])
    low = 4 * TINY_HQ["image"] // TINY_HQ["patch"]
    mask = torch.randn(1, 1, low, low, generator=g)
    use_pts, use_box, use_mask = "points" in kind, "box" in kind, "mask" in kind
    with torch.no_grad():
        ref_masks, ref_iou = official_decode(official, x, points=pts if use_pts else None, labels=labels,
                                             box=box if use_box else None, mask=mask if use_mask else None,
                                             multimask=multimask, hq_token_only=hq_only)
        kw = {}
        if use_pts:
            kw.update(input_points=pts[:, None], input_labels=labels[:, None])
        if use_box:
            kw["input_boxes"] = box[:, None]
        if use_mask:
            kw["input_masks"] = mask
        out = model(image_embeddings=model.get_image_embeddings(x), multimask_output=multimask,
                    hq_token_only=hq_only, **kw)
    # the official decoder returns its best candidate only; transformers returns all 3, best first (and the HQ
    # mask alone with hq_token_only)
    assert out.pred_masks.shape == (1, 1, 3 if multimask and not hq_only else 1, low, low) and ref_masks.std() > 1e-3
    torch.testing.assert_close(out.pred_masks[:, 0, :1], ref_masks, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(out.iou_scores[:, 0, :1], ref_iou, atol=1e-4, rtol=1e-4)


def test_pth_loads_and_predicts_like_the_official_code_through_the_predictor(pth, official):
    handle = load_model(pth)
    assert isinstance(handle.base, HQSamModel) and handle.info.kind == "real"
    assert handle.spec.family == "sam-hq" and "custom" in handle.info.size
    assert handle.embedding_channels == TINY_HQ["out"] + TINY_HQ["embed"]
    frame = make_frame()
    pred = SamPredictor(handle)
    pred.set_image(frame)
    prompt = Prompt(points=np.array([[40.0, 30.0]], np.float32), labels=np.array([1]),
                    box=np.array([30.0, 20.0, 66.0, 50.0], np.float32))
    got = pred.predict(prompt, multimask=True)
    pixels, geo = prepare_image(frame.rgb, handle.image_size)
    with torch.no_grad():
        ref, ref_iou = official_decode(official, pixels[None],
                                       points=torch.as_tensor(to_input_coords(prompt.points, geo))[None],
                                       labels=torch.tensor([[1]]),
                                       box=torch.as_tensor(to_input_boxes(prompt.box, geo)).reshape(1, 4))
    np.testing.assert_allclose(got.low_res_logits[0], ref[0, 0].numpy(), atol=1e-4, rtol=1e-4)
    assert got.masks.shape[1:] == frame.rgb.shape[:2] and got.scores[0] == pytest.approx(float(ref_iou), abs=1e-4)
    again = SamPredictor(handle, cache=pred.cache)  # the cached, stacked embedding decodes the same
    assert again.set_image(frame)["cache_hit"] is True
    np.testing.assert_allclose(again.predict(prompt).low_res_logits, got.low_res_logits, atol=1e-6)


def test_hf_directory_round_trip(tmp_path, official):
    model = _converted(official)
    model.save_pretrained(tmp_path / "sam-hq-tiny")
    handle = load_model(tmp_path / "sam-hq-tiny")
    assert isinstance(handle.base, HQSamModel)
    x = torch.randn(1, 3, 128, 128, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        torch.testing.assert_close(handle.base.get_image_embeddings(x), model.get_image_embeddings(x))


def test_registered_hq_sizes_match_the_official_layout_on_meta_device():
    for size, embed, depth, heads, glob in (("b", 768, 12, 12, (2, 5, 8, 11)), ("h", 1280, 32, 16, (7, 15, 23, 31))):
        parts = build_official_hq(embed=embed, depth=depth, heads=heads, image=1024, patch=16, window=14, out=256,
                                  global_attn=glob, device="meta")
        state = convert_hq_state_dict({f"{p}.{k}": v for p, mod in parts.items() for k, v in mod.state_dict().items()})
        arch = hq_architecture(state)
        assert arch.registry_name == f"sam-hq-vit-{size}" and arch.spec == MODELS[f"sam-hq-vit-{size}"]
        own = build_model(f"sam-hq-vit-{size}", device="meta").state_dict()
        assert {k: tuple(v.shape) for k, v in state.items()} == {k: tuple(v.shape) for k, v in own.items()}
        assert infer_architecture(state).registry_name == f"sam-vit-{size}"  # the plain SAM inside


def test_hq_names_are_listed_and_need_local_weights(tmp_path):
    listed = {m["name"]: m for m in list_models(weights_dir=tmp_path)}
    assert listed["sam-hq-vit-b"]["available"] is False and "sam_hq_vit_b.pth" in listed["sam-hq-vit-b"]["description"]
    assert listed["random:sam-hq-vit-l"]["kind"] == "random"
    with pytest.raises(CheckpointError, match="sam_hq_vit_b"):
        load_model("sam-hq-vit-b", weights_dir=tmp_path)


def test_broken_hq_checkpoints_are_rejected(official, tmp_path):
    state = dict(official.state_dict())
    del state["mask_decoder.compress_vit_feat.0.weight"]
    with pytest.raises(CheckpointError, match="compress_vit_conv1"):
        hq_architecture(convert_hq_state_dict(state))
    with pytest.raises(CheckpointError, match="hf_token"):
        convert_hq_state_dict({"image_encoder.x": torch.zeros(1)})


def test_an_embedding_transform_on_hq_sam_is_refused(pth):
    with pytest.raises(ModelError, match="HQ-SAM"):
        SamPredictor(load_model(pth), embedding_transform=lambda emb, frame: emb)


@pytest.mark.slow
def test_real_size_vit_b_masks_match_the_official_code():
    """SysCV's build_sam_vit_b layout at full size (1024 px, 12 blocks, width 768), random weights."""
    official = build_official_hq(embed=768, depth=12, heads=12, image=1024, patch=16, window=14, out=256,
                                 global_attn=(2, 5, 8, 11))
    state = convert_hq_state_dict(official.state_dict())
    arch = hq_architecture(state)
    assert arch.registry_name == "sam-hq-vit-b"
    model = build_model("sam-hq-vit-b")
    model.load_state_dict(state, strict=True)
    x = torch.randn(1, 3, 1024, 1024, generator=torch.Generator().manual_seed(0))
    pts, labels = torch.tensor([[[300.0, 420.0]]]), torch.tensor([[1]])
    with torch.no_grad():
        ref, _ = official_decode(official, x, points=pts, labels=labels, multimask=True)
        got = model(image_embeddings=model.get_image_embeddings(x), input_points=pts[:, None],
                    input_labels=labels[:, None], multimask_output=True).pred_masks[0, 0, :1]
    a, b = got[0] > 0, ref[0, 0] > 0
    assert 0 < int(b.sum()) < b.numel()
    assert float((a & b).sum() / (a | b).sum()) >= 0.997


def test_fine_tuning_hq_sam_is_refused_before_building_it():
    from backend.errors import ConfigError
    from backend.training.model import build_base

    with pytest.raises(ConfigError, match="HQ-SAM"):
        build_base("sam-hq-vit-b", "random")


def test_a_model_family_outside_the_known_ones_is_refused():
    import dataclasses

    with pytest.raises(ValueError, match="family"):
        dataclasses.replace(MODELS["sam-hq-vit-b"], family="sam-3")

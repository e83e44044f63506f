"""SAM 2: Meta's checkpoint layout -> transformers Sam2Model, and parity with Meta's own `sam2` package
(SAM2ImagePredictor) on random weights, through the key conversion, load_model (.pt and HF directory) and the
predictor."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from backend.errors import CheckpointError, ModelError
from backend.models.cache import EmbeddingCache
from backend.models.loading import list_models, load_model
from backend.models.predictor import SamPredictor
from backend.models.prompt import Prompt
from backend.models.registry import MODELS, build_model
from backend.models.sam2_convert import convert_sam2_state_dict, is_sam2_layout, sam2_architecture
from backend.models.sam2_model import Sam2ImageModel
from tests.backend.models.sam2_builders import build_meta_sam2, meta_image_predictor

H, W, S = 180, 240, 256


@pytest.fixture(scope="module")
def meta():
    torch.set_num_threads(1)
    return build_meta_sam2(seed=0)


@pytest.fixture(scope="module")
def pt(tmp_path_factory, meta):
    path = tmp_path_factory.mktemp("sam2") / "sam2.1_hiera_toy_test.pt"
    torch.save({"model": meta.state_dict()}, path)  # Meta's release format: the state dict under "model"
    return path


@pytest.fixture(scope="module")
def image():
    rng = np.random.default_rng(0)
    img = (rng.random((H, W, 3)) * 255).astype(np.uint8)
    img[40:120, 60:160] = (200, 30, 30)
    return img


@pytest.fixture(scope="module")
def pair(meta, pt, image):
    ours = SamPredictor(load_model(pt))
    ours.set_image(image)
    ref = meta_image_predictor(meta)
    ref.set_image(image)
    return ours, ref


def _to_meta(xy: np.ndarray) -> np.ndarray:
    """Our pixel convention ((0, 0) = the top-left pixel's centre, mapped (x + 0.5) * s - 0.5) as the coordinates
    Meta's predictor maps (x * s) to the same model-input point: both predictors then see one prompt."""
    p = np.asarray(xy, np.float64).reshape(-1, 2)
    q = p.copy()
    q[:, 0] = ((p[:, 0] + 0.5) * S / W - 0.5) * W / S
    q[:, 1] = ((p[:, 1] + 0.5) * S / H - 0.5) * H / S
    return q


def _iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a & b).sum((-2, -1)) / np.maximum((a | b).sum((-2, -1)), 1)


def test_converted_keys_and_shapes_match_sam2model_exactly(meta):
    state = convert_sam2_state_dict(meta.state_dict())
    assert is_sam2_layout(meta.state_dict()) and is_sam2_layout(state)
    arch = sam2_architecture(state)
    own = build_model("sam2-toy").state_dict()
    assert {k: tuple(v.shape) for k, v in state.items()} == {k: tuple(v.shape) for k, v in own.items()}
    assert arch.registry_name == "sam2-toy" and arch.spec.family == "sam2"
    # the four point embeddings are stacked in order; the Gaussian matrix is tied
    pe = meta.state_dict()
    assert torch.equal(state["prompt_encoder.point_embed.weight"][2], pe["sam_prompt_encoder.point_embeddings.2.weight"][0])
    assert torch.equal(state["shared_image_embedding.positional_embedding"],
                       pe["sam_prompt_encoder.pe_layer.positional_encoding_gaussian_matrix"])


@pytest.mark.parametrize("multimask", [True, False])
@pytest.mark.parametrize("kind", ["points", "box", "box+points", "points+mask"])
def test_masks_match_meta_sam2_image_predictor(pair, kind, multimask):
    ours, ref = pair
    pts, labels = np.array([[100.0, 80.0], [30.0, 150.0]]), np.array([1, 0])
    box = np.array([50.0, 30.0, 170.0, 130.0])
    use_pts, use_box = "points" in kind, "box" in kind
    mask = None
    if "mask" in kind:
        mask = ours.predict(Prompt(points=pts[:1], labels=labels[:1]), multimask=False).low_res_logits[0]
    kw = dict(points=pts, labels=labels) if use_pts else {}
    a = ours.predict(Prompt(**kw, box=box if use_box else None, mask_input=mask), multimask=multimask)
    m, scores, low = ref.predict(point_coords=_to_meta(pts) if use_pts else None,
                                 point_labels=labels if use_pts else None,
                                 box=_to_meta(box).reshape(4) if use_box else None,
                                 mask_input=None if mask is None else mask[None], multimask_output=multimask)
    assert a.masks.shape == m.shape == ((3 if multimask else 1), H, W)
    assert 0.02 < a.masks.mean() < 0.98  # a mask with an edge, not an empty or full one
    assert _iou(a.masks, m.astype(bool)).min() >= 0.997
    np.testing.assert_allclose(a.low_res_logits, low, atol=1e-4)
    np.testing.assert_allclose(a.scores, scores, atol=1e-4)


def test_the_packed_embedding_is_lossless_and_the_cache_keys_it_by_family(pt, image):
    handle = load_model(pt)
    model: Sam2ImageModel = handle.base
    x = torch.randn(1, 3, S, S)
    packed = model.get_image_embeddings(x)
    assert packed.shape == (1, 4 * 32, S // 16, S // 16) == (1, handle.embedding_channels, 16, 16)
    maps = model.unpack(packed)
    assert [tuple(m.shape[1:]) for m in maps] == [(4, 64, 64), (8, 32, 32), (32, 16, 16)]
    assert torch.equal(model.pack(maps), packed)
    cache = EmbeddingCache(4)
    pred = SamPredictor(handle, cache=cache)
    assert not pred.set_image(image)["cache_hit"]
    key = pred._state.key
    assert key in cache and key.transform == "sam2|resize-square:256" and key.model_id.startswith("sam2-toy:")
    assert pred.set_image(image)["cache_hit"]


def test_hf_directory_round_trip_gives_the_same_masks(tmp_path, pt, image):
    handle = load_model(pt)
    handle.base.save_pretrained(tmp_path / "sam2.1-hiera-toy")
    again = load_model(tmp_path / "sam2.1-hiera-toy")
    assert isinstance(again.base, Sam2ImageModel) and again.info.size == "sam2-toy"
    p1, p2 = SamPredictor(handle), SamPredictor(again)
    p1.set_image(image), p2.set_image(image)
    prompt = Prompt.point(100, 80)
    np.testing.assert_array_equal(p1.predict(prompt).masks, p2.predict(prompt).masks)


def test_registered_release_sizes_are_recognised_from_their_shapes():
    for name in ("sam2-hiera-tiny", "sam2-hiera-small", "sam2-hiera-base-plus", "sam2-hiera-large"):
        state = build_model(name, device="meta").state_dict()
        assert sam2_architecture(state).registry_name == name
        assert MODELS[name].family == "sam2" and "cannot be downloaded" in MODELS[name].description
    names = {m["name"]: m for m in list_models()}
    assert names["sam2-hiera-large"]["available"] is False and "random:sam2-toy" in names


def test_bad_sam2_checkpoints_are_refused_with_a_reason(tmp_path, meta):
    state = convert_sam2_state_dict(meta.state_dict())
    odd = {k: v for k, v in state.items() if not k.startswith("vision_encoder.backbone.blocks.4.")}
    with pytest.raises(CheckpointError, match="unregistered size"):
        sam2_architecture(odd)
    with pytest.raises(CheckpointError, match="not a Meta SAM 2"):
        convert_sam2_state_dict({"image_encoder.blocks.0.x": torch.zeros(1)})
    with pytest.raises(CheckpointError, match="no weights|cannot be downloaded|no local weights"):
        load_model("sam2-hiera-tiny", weights_dir=tmp_path)
    with pytest.raises(ModelError, match="depth fusion"):
        h = load_model("random:sam2-toy")
        SamPredictor(h, embedding_transform=lambda e, f: e)

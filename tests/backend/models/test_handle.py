"""LoadedModel: PEFT adapters and depth-fusion heads switched on one base without reloading it."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from peft import LoraConfig
from safetensors.torch import save_file
from torch import nn

from backend.errors import CheckpointError, ModelError
from backend.models.cache import EmbeddingCache
from backend.models.handle import ModelInfo
from backend.models.loading import load_model
from backend.models.predictor import SamPredictor
from backend.models.preprocess import prepare_depth
from backend.models.prompt import Prompt
from tests.backend.models.sam_builders import make_frame
from tests.helpers import random_sam_tiny


def _lora(r: int = 4, **kw) -> LoraConfig:
    return LoraConfig(r=r, lora_alpha=2 * r, target_modules=["attn.qkv", "attn.proj"], init_lora_weights=False, **kw)


def _add(handle, name: str, seed: int, **kw) -> None:
    torch.manual_seed(seed)
    handle.add_adapter(name, _lora(**kw))


def test_adapters_switch_without_reloading_the_base():
    h = random_sam_tiny(0)
    frame = make_frame(seed=3)
    base_obj, qkv_w = h.base, h.base.vision_encoder.layers[0].attn.qkv.weight.detach().clone()
    zero = SamPredictor(h, adapter=None)
    zero.set_image(frame)
    e0 = zero.image_embedding.clone()

    _add(h, "one", 1)
    _add(h, "two", 2)
    assert h.adapters == ["one", "two"] and h.base is base_obj
    embs = {}
    cache = EmbeddingCache(8)
    for name in (None, "one", "two", None):
        p = SamPredictor(h, adapter=name, cache=cache)
        p.set_image(frame)
        embs.setdefault(name, p.image_embedding)
    torch.testing.assert_close(embs[None], e0)  # zero-shot is the untouched base
    assert not torch.allclose(embs["one"], e0) and not torch.allclose(embs["one"], embs["two"])
    assert torch.equal(h.base.vision_encoder.layers[0].attn.qkv.base_layer.weight, qkv_w)  # base weights never changed

    assert h.adapter_id("one") == "one#v1"
    _add(h, "one", 5)  # re-adding bumps the version, so its old cache entries are never reused
    assert h.adapter_id("one") == "one#v2"
    p = SamPredictor(h, adapter="one", cache=cache)
    assert p.set_image(frame)["cache_hit"] is False

    h.set_adapter("two")
    act = SamPredictor(h, cache=cache)  # follows the model's active adapter
    assert act.set_image(frame)["cache_hit"] is True
    torch.testing.assert_close(act.image_embedding, embs["two"])
    with pytest.raises(ModelError, match="no adapter named 'c'"):
        h.set_adapter("c")


def test_saved_adapter_loads_by_path(tmp_path):
    h = random_sam_tiny(0)
    base_path = tmp_path / "base.safetensors"
    save_file({k: v.detach().clone().contiguous() for k, v in h.base.state_dict().items()}, str(base_path))
    _add(h, "tuned", 7)
    frame = make_frame(seed=5)
    p = SamPredictor(h, adapter="tuned")
    p.set_image(frame)
    ref = p.predict(Prompt.point(40, 30))
    h.peft.save_pretrained(tmp_path / "adapters", selected_adapters=["tuned"])
    src = tmp_path / "adapters" / "tuned"
    assert (src / "adapter_config.json").exists()

    loaded = load_model(base_path, adapter=src)
    assert loaded.adapters == ["tuned"] and loaded.active_adapter == "tuned"
    q = SamPredictor(loaded)
    q.set_image(frame)
    got = q.predict(Prompt.point(40, 30))
    np.testing.assert_allclose(got.low_res_logits, ref.low_res_logits, atol=1e-4, rtol=1e-4)
    with pytest.raises(CheckpointError, match="not a PEFT adapter directory"):
        loaded.load_adapter(tmp_path)


def test_zero_shot_also_restores_a_trained_mask_decoder():
    h = random_sam_tiny(0)
    frame = make_frame(seed=8)
    p0 = SamPredictor(h, adapter=None)
    p0.set_image(frame)
    ref = p0.predict(Prompt.point(40, 30)).low_res_logits
    _add(h, "dec", 3, modules_to_save=["mask_decoder"])
    with torch.no_grad():  # "train" the adapter's copy of the decoder
        for name, prm in h.base.named_parameters():
            if "modules_to_save.dec" in name:
                prm.add_(0.1)
    zero, tuned = SamPredictor(h, adapter=None), SamPredictor(h, adapter="dec")
    zero.set_image(frame)
    tuned.set_image(frame)
    np.testing.assert_allclose(zero.predict(Prompt.point(40, 30)).low_res_logits, ref, atol=1e-5)
    assert not np.allclose(tuned.predict(Prompt.point(40, 30)).low_res_logits, ref, atol=1e-3)


class _ShiftByDepth(nn.Module):
    """A stand-in depth-fusion head with the real interface: adds a learned map of mean depth."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(1, channels, 1)
        self.calls: list[tuple[tuple[int, ...], tuple[int, ...]]] = []

    def fuse(self, emb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        self.calls.append((tuple(emb.shape), tuple(depth.shape)))
        d = nn.functional.adaptive_avg_pool2d(depth, emb.shape[-2:])
        return emb + self.proj(d)


def test_fusion_head_is_applied_and_keyed_and_reuses_the_encoder():
    h = random_sam_tiny(0)
    head = _ShiftByDepth(h.spec.out_channels)
    h.add_fusion("depth", head)
    frame = make_frame(seed=6)
    cache = EmbeddingCache(8)
    plain = SamPredictor(h, cache=cache)
    plain.set_image(frame)
    fused = SamPredictor(h, embedding_transform="depth", cache=cache)
    assert fused.set_image(frame)["cache_hit"] is False
    S, g = h.image_size, h.spec.grid
    assert head.calls == [((1, h.spec.out_channels, g, g), (1, 1, S, S))]
    assert not torch.allclose(fused.image_embedding, plain.image_embedding)
    assert cache.stats.hits == 1  # the raw encoder embedding was reused, only the head ran
    assert fused.set_image(frame)["cache_hit"] is True and len(head.calls) == 1
    a = plain.predict(Prompt.point(40, 30))
    b = fused.predict(Prompt.point(40, 30))
    assert not np.allclose(a.low_res_logits, b.low_res_logits)
    with pytest.raises(ModelError, match="needs a frame"):
        fused.set_image(frame.rgb)
    with pytest.raises(ModelError, match="no depth-fusion head named 'x'"):
        SamPredictor(h, embedding_transform="x")


def test_prepare_depth_keeps_holes_and_aligns_with_the_image():
    depth = np.zeros((60, 120), np.float32)
    depth[:, 60:] = 2.0
    out = prepare_depth(depth, 64)
    assert out.shape == (1, 1, 64, 64)
    assert set(np.unique(out.numpy()).tolist()) <= {0.0, 2.0}  # nearest: no invented depths
    assert (out[0, 0, 32:] == 0).all()  # padding below the 120x60 -> 64x32 image is "missing"
    assert (out[0, 0, :32, 33:] == 2).all() and (out[0, 0, :32, :31] == 0).all()


def test_model_info_labels_random_models():
    with pytest.raises(ValueError, match="kind"):
        ModelInfo("x", "pretend", "", "")
    r = ModelInfo("sam-vit-b", "random", "random init (seed=0)", "sam-vit-b")
    assert not r.pretrained and "random init" in r.label and r.to_dict()["label"] == r.label
    assert ModelInfo("sam-vit-b", "real", "/x.pth", "sam-vit-b").label == "sam-vit-b"


def test_the_project_depth_fusion_head_plugs_in():
    from backend.models.depth_fusion import DepthFusion

    h = random_sam_tiny(0)
    torch.manual_seed(0)
    h.add_fusion("repsam-depth", DepthFusion(h.spec.out_channels, width=16))
    frame = make_frame(seed=2)
    p = SamPredictor(h, embedding_transform="repsam-depth")
    p.set_image(frame)
    assert p.image_embedding.shape == (1, h.spec.out_channels, h.embedding_grid, h.embedding_grid)
    pred = p.predict(Prompt.point(40, 30))
    assert pred.masks.shape == (3, frame.height, frame.width) and np.isfinite(pred.scores).all()

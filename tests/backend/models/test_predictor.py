"""SamPredictor on a real (random-init) sam-tiny: wiring against SamModel, shapes, cache, prefetch, errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from backend.errors import ModelError, PromptError
from backend.models.cache import EmbeddingCache
from backend.models.predictor import SamPredictor
from backend.models.preprocess import prepare_image, upscale_logits
from backend.models.prompt import Prompt
from backend.models.refine import GuidedRefineConfig, guide_stats, refine_masks
from tests.backend.models.sam_builders import make_frame


def test_predict_before_set_image_names_set_image(tiny):
    with pytest.raises(ModelError, match=r"set_image\(frame\) before predict"):
        SamPredictor(tiny).predict(Prompt.point(1, 1))


def test_outputs_at_full_resolution(tiny, frame):
    p = SamPredictor(tiny)
    info = p.set_image(frame)
    assert info["cache_hit"] is False and info["embed_ms"] > 0
    prompt = Prompt(points=[[40, 30], [100, 80]], labels=[1, 0], box=[30, 20, 70, 50])
    pred = p.predict(prompt)
    assert pred.masks.shape == (3, frame.height, frame.width) and pred.masks.dtype == bool
    assert pred.scores.shape == (3,) and pred.scores.dtype == np.float32
    low = 4 * tiny.image_size // tiny.spec.patch  # the decoder's masks: 4x the embedding grid
    assert pred.low_res_logits.shape == (3, low, low)
    assert set(pred.timings) == {"embed_ms", "decode_ms", "cache_hit"} and pred.timings["decode_ms"] > 0
    assert pred.best_mask.shape == (frame.height, frame.width)
    one = p.predict(prompt, multimask=False)
    assert one.masks.shape == (1, frame.height, frame.width)


def test_matches_a_direct_samodel_forward(tiny):
    # a 256x256 image: the model input is the image scaled by s = S / 256, so input coords are (x + 0.5) * s - 0.5
    frame = make_frame(256, 256, seed=4)
    p = SamPredictor(tiny, refine=None)  # SAM's own bilinear upscale (the default refinement is tested below)
    p.set_image(frame)
    pts, box = np.array([[60.0, 70.0], [200.0, 30.0]]), np.array([40.0, 50.0, 130.0, 140.0])
    pred = p.predict(Prompt(points=pts, labels=[1, 0], box=box))
    S = tiny.image_size
    s = S / 256
    pixels, _ = prepare_image(frame.rgb, S)
    with torch.no_grad():
        out = tiny.base(pixel_values=pixels[None], input_points=torch.tensor((pts + 0.5) * s - 0.5).float()[None, None],
                        input_labels=torch.tensor([[[1, 0]]]),
                        input_boxes=torch.tensor((box + 0.5) * s - 0.5).float()[None, None])
    torch.testing.assert_close(torch.from_numpy(pred.low_res_logits), out.pred_masks[0, 0], atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(torch.from_numpy(pred.scores), out.iou_scores[0, 0], atol=1e-5, rtol=1e-4)
    full = torch.nn.functional.interpolate(out.pred_masks[0, 0][:, None], size=(S, S), mode="bilinear",
                                           align_corners=False)
    full = torch.nn.functional.interpolate(full, size=(256, 256), mode="bilinear", align_corners=False)[:, 0]
    assert (pred.masks == (full > 0).numpy()).mean() > 0.999


def test_sam_tiny_masks_are_refined_by_default_and_can_be_plain(tiny, frame):
    assert tiny.mask_refine == GuidedRefineConfig() and tiny.mask_refine is not None
    prompt = Prompt(points=[[60, 50]], labels=[1])
    default, plain = SamPredictor(tiny), SamPredictor(tiny, refine=None)
    default.set_image(frame)
    plain.set_image(frame)
    a, b = default.predict(prompt), plain.predict(prompt)
    np.testing.assert_array_equal(a.low_res_logits, b.low_res_logits)  # the same decode, upscaled two ways
    geo = default._state.geo
    want = refine_masks(torch.from_numpy(a.low_res_logits), geo, guide_stats(frame.rgb, GuidedRefineConfig()))
    np.testing.assert_array_equal(a.masks, want)
    np.testing.assert_array_equal(b.masks, (upscale_logits(torch.from_numpy(b.low_res_logits), geo) > 0).numpy())
    assert (a.upscale, b.upscale, default.predict(prompt, refine=False).upscale) == ("guided", "bilinear", "bilinear")
    with pytest.raises(ModelError, match="GuidedRefineConfig or None"):
        SamPredictor(tiny, refine="guided")


def test_cache_hits_and_keys(tiny):
    cache = EmbeddingCache(4)
    a, b = make_frame(seed=1), make_frame(seed=2)
    p = SamPredictor(tiny, cache=cache)
    assert p.set_image(a)["cache_hit"] is False
    emb = p.image_embedding.clone()
    q = SamPredictor(tiny, cache=cache)  # another predictor (another client) sharing the cache
    assert q.set_image(a)["cache_hit"] is True
    assert torch.equal(q.image_embedding, emb)
    assert q.set_image(b)["cache_hit"] is False and not torch.equal(q.image_embedding, emb)
    assert p.set_image(a.rgb)["cache_hit"] is False  # a bare array hashes differently from the frame (no depth)
    pred = p.predict(Prompt.point(10, 10))
    assert pred.timings["cache_hit"] is False


def test_mask_input_refines_and_is_checked(tiny, frame):
    p = SamPredictor(tiny)
    p.set_image(frame)
    first = p.predict(Prompt.point(40, 30))
    again = p.predict(Prompt.point(40, 30).with_mask(first.low_res_logits[first.best]))
    assert not np.allclose(again.low_res_logits, first.low_res_logits)
    low = 4 * tiny.image_size // tiny.spec.patch
    with pytest.raises(PromptError, match=rf"takes low-res logits of shape \({low}, {low}\)"):
        p.predict(Prompt.point(40, 30).with_mask(np.zeros((256, 256))))


def test_bad_prompts_raise_prompt_error(tiny, frame):
    p = SamPredictor(tiny)
    p.set_image(frame)
    with pytest.raises(PromptError, match="empty"):
        p.predict(Prompt())
    with pytest.raises(PromptError, match="outside the 128x96 image"):
        p.predict(Prompt.point(500, 10))
    with pytest.raises(PromptError, match="needs a Prompt"):
        p.predict({"points": [[1, 1]]})
    with pytest.raises(ModelError, match="uint8"):
        p.set_image(np.zeros((10, 10)))


def test_prefetch_computes_ahead_and_set_image_uses_it(tiny):
    cache = EmbeddingCache(4)
    nxt = make_frame(seed=9)
    with SamPredictor(tiny, cache=cache) as p:
        fut = p.prefetch(nxt)
        emb = fut.result(timeout=60)
        assert p.set_image(nxt)["cache_hit"] is True
        assert torch.equal(p.image_embedding, emb)
        assert p.prefetch(nxt).result() is emb  # already cached: no recomputation
    fresh = SamPredictor(tiny, cache=EmbeddingCache(2))
    fresh.set_image(nxt)
    torch.testing.assert_close(fresh.image_embedding, emb)

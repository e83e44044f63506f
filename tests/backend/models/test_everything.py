"""Segment everything against Meta's own `SamAutomaticMaskGenerator` (segment-anything, a dev dependency) on the same
image embedding and the same decoder weights: the same masks, scores and order, on the shipped sam-tiny and on a
random-weights real-size ViT-B; the pure maths against Meta's `utils/amg.py`.

Meta's generator imports torchvision for two things only: `batched_nms` / `box_area` and the PIL resize of its
`set_image`. torchvision is not installed here (its PyPI build needs CUDA torch), so `bench._meta_amg` registers a
stand-in with the plain-loop greedy NMS written here (independent of `backend.models.amg.box_nms`) and hands
Meta's predictor our cached embedding: the comparison is of everything after the encoder.
"""

from __future__ import annotations


import numpy as np
import pytest
import torch

from backend.errors import ConfigError
from backend.models import amg
from backend.models.everything import EverythingConfig, segment_everything
from backend.models.predictor import SamPredictor
from bench._meta_amg import (import_meta_amg, import_meta_modeling, load_decoder_into_meta, meta_decoder_like,
                             meta_generator)


def _loop_nms(boxes, scores, idxs, iou_threshold):
    """Greedy NMS over XYXY boxes, one box at a time (torchvision's `batched_nms` with one category)."""
    order = sorted(range(len(scores)), key=lambda i: -float(scores[i]))
    keep, b = [], boxes.double().tolist()
    for i in order:
        ok = True
        for j in keep:
            ix = max(0.0, min(b[i][2], b[j][2]) - max(b[i][0], b[j][0]))
            iy = max(0.0, min(b[i][3], b[j][3]) - max(b[i][1], b[j][1]))
            inter = ix * iy
            a_i = (b[i][2] - b[i][0]) * (b[i][3] - b[i][1])
            a_j = (b[j][2] - b[j][0]) * (b[j][3] - b[j][1])
            if inter / (a_i + a_j - inter) > iou_threshold:
                ok = False
                break
        if ok:
            keep.append(i)
    return torch.as_tensor(keep, dtype=torch.int64)


@pytest.fixture(scope="module")
def meta_amg():
    try:
        return import_meta_amg(_loop_nms)
    except ImportError as e:
        pytest.skip(str(e))


def _shapes(h=120, w=160, seed=0) -> np.ndarray:
    """uint8[h, w, 3]: five flat-coloured shapes (squares, discs) on a soft gradient, several objects to find."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:h, :w]
    rgb = np.stack([40 + 60 * xx / w, 50 + 40 * yy / h, 70 + 0 * xx], -1)
    for _ in range(5):
        cx, cy, r = rng.integers(15, w - 15), rng.integers(15, h - 15), rng.integers(8, 20)
        region = (np.abs(xx - cx) < r) & (np.abs(yy - cy) < r) if rng.random() < 0.5 else \
            (xx - cx) ** 2 + (yy - cy) ** 2 < r * r
        rgb[region] = rng.integers(120, 255, 3)
    return rgb.astype(np.uint8)


def _compare(ours, theirs, cfg, *, ordered=True, stab_tol=0.01):
    """The same masks in the same order, except those whose score lies within float noise of a threshold (the two
    decoders' logits differ by ~1e-5, so such a mask may pass one filter and not the other)."""
    def clear(r):
        return abs(r["stability_score"] - cfg.stability_score_thresh) > stab_tol and \
            abs(r["predicted_iou"] - cfg.pred_iou_thresh) > 1e-3
    ours, theirs = [r for r in ours if clear(r)], [r for r in theirs if clear(r)]
    assert len(ours) == len(theirs) > 5, (len(ours), len(theirs))
    if not ordered:  # the same masks per grid point (near-equal scores of different points may swap ranks)
        key = lambda r: (tuple(r["point_coords"][0]), -r["predicted_iou"])  # noqa: E731
        ours, theirs = sorted(ours, key=key), sorted(theirs, key=key)
    for a, b in zip(ours, theirs):
        inter = np.logical_and(a["segmentation"], b["segmentation"]).sum()
        union = np.logical_or(a["segmentation"], b["segmentation"]).sum()
        assert inter / union > 0.995
        assert a["predicted_iou"] == pytest.approx(b["predicted_iou"], abs=5e-4)
        assert a["stability_score"] == pytest.approx(b["stability_score"], abs=stab_tol)
        assert np.allclose(a["point_coords"], b["point_coords"], atol=1e-6)


@pytest.mark.slow
def test_parity_with_meta_on_the_shipped_sam_tiny(meta_amg):
    from backend.models.loading import load_model

    torch.set_num_threads(2)
    model = load_model("sam-tiny")
    meta_sam = meta_decoder_like(model.base.config)
    assert load_decoder_into_meta(meta_sam, model.base) > 40
    pred = SamPredictor(model, refine=None)
    rgb = _shapes(seed=2)
    pred.set_image(rgb)
    cfg = EverythingConfig(points_per_side=10, points_per_batch=25, pred_iou_thresh=0.3,
                           stability_score_thresh=0.6, min_mask_region_area=30)
    ours = segment_everything(pred, cfg)
    theirs = meta_generator(meta_amg, meta_sam, pred, cfg).generate(rgb)
    _compare(ours, theirs, cfg)


@pytest.mark.slow
def test_parity_with_meta_on_a_random_real_size_vit_b(meta_amg, tmp_path):
    from backend.models.loading import load_model

    torch.set_num_threads(2)
    m = import_meta_modeling()
    from segment_anything.build_sam import build_sam_vit_b  # noqa: E402  (Meta's own real-size builder)

    torch.manual_seed(0)
    meta_sam = build_sam_vit_b(checkpoint=None).eval()
    with torch.no_grad():  # Meta zero-inits some tensors: perturb so the decoder is informative
        g = torch.Generator().manual_seed(1)
        for p in meta_sam.prompt_encoder.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=g))
        for p in meta_sam.mask_decoder.parameters():  # and so the masks depend on the point
            p.add_(0.2 * torch.randn(p.shape, generator=g))
    assert isinstance(meta_sam, m.Sam)
    torch.save(meta_sam.state_dict(), tmp_path / "vit_b.pth")
    model = load_model(tmp_path / "vit_b.pth")
    assert model.image_size == 1024
    pred = SamPredictor(model, refine=None)
    rgb = _shapes(96, 128, seed=4)
    # the 1024-px encoder is not what is compared (both generators get the same embedding): a smooth random
    # embedding goes into the predictor's cache under this image's key, so set_image finds it there
    from backend.models.predictor import image_hash

    g = torch.Generator().manual_seed(5)
    emb = torch.nn.functional.avg_pool2d(torch.randn(1, 256, 64, 64, generator=g), 5, 1, 2) * 3
    pred.cache.put(pred._keys(image_hash(rgb))[2], emb)
    assert pred.set_image(rgb)["cache_hit"]
    # random weights give logits of ~0.1: a stability offset to their scale keeps the filter meaningful
    # random masks overlap a lot: NMS off (1.0) keeps every mask for the comparison (sam-tiny's test runs NMS at
    # Meta's 0.7); the stability filter at the logits' scale still drops some
    cfg = EverythingConfig(points_per_side=8, points_per_batch=16, pred_iou_thresh=0.0, stability_score_thresh=0.5,
                           stability_score_offset=0.02, box_nms_thresh=1.0)
    ours = segment_everything(pred, cfg)
    theirs = meta_generator(meta_amg, meta_sam, pred, cfg).generate(rgb)
    # a 0.02 offset on a 96 x 128 image: a few pixels near the cut-off flip between the decoders' logits
    _compare(ours, theirs, cfg, ordered=False, stab_tol=0.04)


def test_the_maths_matches_metas_amg_utils(meta_amg):
    from segment_anything.utils import amg as meta

    assert np.allclose(amg.point_grid(7), meta.build_point_grid(7))
    rng = torch.Generator().manual_seed(0)
    logits = torch.randn(6, 30, 40, generator=rng) * 3
    logits[2] = -10  # an empty mask
    masks = logits > 0
    assert torch.equal(amg.masks_to_boxes(masks), meta.batched_mask_to_box(masks).long())
    assert torch.allclose(amg.stability_score(logits, 0.0, 1.0), meta.calculate_stability_score(logits, 0.0, 1.0),
                          equal_nan=True)
    boxes = torch.rand(40, 4, generator=rng) * 50
    boxes[:, 2:] += boxes[:, :2]
    scores = torch.rand(40, generator=rng)
    assert amg.box_nms(boxes, scores, 0.3).tolist() == _loop_nms(boxes, scores, None, 0.3).tolist()
    m = np.zeros((40, 40), bool)
    m[5:30, 5:30] = True
    m[10:12, 10:12] = False  # a 4-px hole
    m[35:37, 35:37] = True  # a 4-px island
    for mode in ("holes", "islands"):
        got, changed = amg.remove_small_regions(m, 10, mode=mode)
        want, want_changed = meta.remove_small_regions(m, 10, mode=mode)
        assert changed == want_changed and np.array_equal(got, want)
    with pytest.raises(ConfigError, match="points_per_side"):
        EverythingConfig(points_per_side=0)
    assert EverythingConfig.from_dict(EverythingConfig(points_per_batch=8).to_dict()) == EverythingConfig(points_per_batch=8)

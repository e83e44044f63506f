"""Carrying a mask along optical flow follows a known motion, the depth gate drops pixels that bled onto the
background, a mask survives the round trip through SAM's low-res logits, and the prompt lies inside the mask."""

import numpy as np
import pytest
import torch

from backend.models.preprocess import geometry, upscale_logits
from backend.sequences import FlowConfig, PropagationConfig, backward_flow, carry_mask, mask_prompt, mask_to_logits
from backend.training.metrics import iou

H, W = 72, 96


def textured(rng):
    small = rng.integers(0, 255, (H // 4, W // 4 + 4, 3)).astype(np.float32)
    import cv2
    return cv2.resize(small, ((W // 4 + 4) * 4, H), interpolation=cv2.INTER_CUBIC).clip(0, 255).astype(np.uint8)


def test_a_carried_mask_follows_a_translation():
    big = textured(np.random.default_rng(0))
    prev, nxt = big[:, 8:8 + W], big[:, 5:5 + W]  # the scene moves 3 px right
    mask = np.zeros((H, W), bool)
    mask[20:50, 30:60] = True
    moved = np.roll(mask, 3, axis=1)
    carried = carry_mask(mask, backward_flow(prev, nxt))
    assert iou(carried, moved) > 0.9 and iou(carried, moved) > iou(mask, moved) + 0.1


def test_the_depth_gate_drops_pixels_whose_depth_jumps():
    rgb = textured(np.random.default_rng(1))[:, :W]
    mask = np.zeros((H, W), bool)
    mask[10:40, 10:40] = True
    flow = np.zeros((H, W, 2), np.float32)  # nothing moved in colour, but a strip of the mask is now far away
    prev_d = np.full((H, W), 0.6, np.float32)
    next_d = prev_d.copy()
    next_d[:, 30:] = 1.2
    gated = carry_mask(mask, flow, prev_depth=prev_d, next_depth=next_d)
    assert gated[10:40, 10:30].all() and not gated[:, 30:].any()
    off = carry_mask(mask, flow, prev_depth=prev_d, next_depth=next_d, config=FlowConfig(use_depth=False))
    assert (off == mask).all()
    assert carry_mask(mask, flow, prev_depth=prev_d, next_depth=np.zeros_like(prev_d)).sum() == mask.sum()
    assert rgb.shape == (H, W, 3)


def test_mask_logits_round_trip_through_the_models_low_res_frame():
    mask = np.zeros((H, W), bool)
    mask[12:60, 20:70] = True
    logits = mask_to_logits(mask, image_size=64, low_res_size=16)
    assert logits.shape == (16, 16) and logits.max() > 0 > logits.min()
    back = upscale_logits(torch.from_numpy(logits), geometry((H, W), 64)).numpy() > 0
    assert iou(back, mask) > 0.9


def test_the_prompt_has_the_box_and_interior_points_of_the_mask():
    mask = np.zeros((H, W), bool)
    mask[10:30, 10:80] = True
    p = mask_prompt(mask, n_points=3, image_size=64, low_res_size=16)
    assert p.box.tolist() == [10, 10, 80, 30] and p.mask_input.shape == (16, 16)
    assert 1 < p.n_points <= 3 and all(mask[int(y), int(x)] for x, y in p.points)
    assert len({tuple(q) for q in p.points.tolist()}) == p.n_points


@pytest.mark.parametrize("bad", [dict(direction="sideways"), dict(n_points=0), dict(min_score=2.0),
                                 dict(max_area_ratio=1.0), dict(max_centroid_shift=0.0), dict(max_frames=0),
                                 dict(max_score_drop=0.0)])
def test_config_rejects_bad_fields_by_name(bad):
    with pytest.raises(ValueError, match=f"PropagationConfig.{next(iter(bad))}"):
        PropagationConfig(**bad)
    with pytest.raises(ValueError, match="FlowConfig.poly_n"):
        FlowConfig(poly_n=6)


def test_config_round_trips_through_a_dict():
    c = PropagationConfig(direction="forward", flow=FlowConfig(depth_tol_m=0.1))
    assert PropagationConfig.from_dict(c.to_dict()) == c

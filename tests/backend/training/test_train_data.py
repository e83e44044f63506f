"""Frames -> training tensors, seeded batches and the training / evaluation prompts."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from backend.errors import DatasetError, PromptError
from backend.training.config import PromptConfig
from backend.training.data import batch_indices, load_frames, make_batch, prepare_frame, toy_frames
from backend.training.prompts import corrective_points, eval_prompts, jittered_box, sample_prompts, tight_box


def test_eval_prompts_are_the_centre_and_tight_box():
    m = np.zeros((30, 40), bool)
    m[5:16, 10:21] = True  # 11 x 11 square: the farthest interior point is its centre
    pt, box = eval_prompts(m)
    assert tuple(pt) == (15, 10) and tuple(box) == (10, 5, 20, 15)
    with pytest.raises(PromptError):
        eval_prompts(np.zeros((4, 4), bool))


def test_training_prompts_are_seeded_and_inside_their_objects():
    f = prepare_frame(toy_frames("train", 1)[0], 128)
    a = sample_prompts(f.instances, f.ids, 6, np.random.default_rng(1), box_fraction=0.5)
    b = sample_prompts(f.instances, f.ids, 6, np.random.default_rng(1), box_fraction=0.5)
    for k in a:
        assert torch.equal(a[k], b[k])
    assert a["valid"].all()
    for m, (x, y) in zip(a["masks"], a["points"].long()):
        assert m[y, x]
    assert torch.all(a["boxes"][:3] == 0) and torch.all(a["boxes"][3:, 2:] >= a["boxes"][3:, :2])
    empty = sample_prompts(f.instances, np.array([], np.int32), 2, np.random.default_rng(0))
    assert not empty["valid"].any()


def test_jittered_box_stays_near_the_tight_box():
    m = np.zeros((128, 128), bool)
    m[40:80, 30:90] = True
    tb = tight_box(m)
    boxes = np.stack([jittered_box(m, np.random.default_rng(s)) for s in range(50)])
    assert np.all(boxes >= 0) and np.all(boxes <= 127)
    assert np.abs(boxes - tb).mean() < 6 and np.abs(boxes - tb).max() > 0


def test_corrective_click_lands_in_the_error_region():
    tgt = torch.zeros(1, 32, 32, dtype=torch.bool)
    tgt[0, 8:24, 8:24] = True
    logits = torch.where(tgt, 5.0, -5.0)
    logits[0, 8:24, 8:16] = -5.0  # left half missed -> positive click there
    pts, lab = corrective_points(logits, tgt, np.random.default_rng(0))
    x, y = pts[0].long().tolist()
    assert lab[0] == 1 and 8 <= x < 16 and 8 <= y < 24


def test_prepare_frame_pads_and_filters_small_objects():
    fr = toy_frames("train", 1)[0]
    p = prepare_frame(fr, 128, min_area_px=1)
    assert p.image.shape == (3, 128, 128) and p.depth.shape == (1, 128, 128)
    assert p.instances.shape == (128, 128) and np.all(p.instances[96:] == 0)  # 96x72 -> 128x96 + padding
    assert set(p.ids) == set(fr.instance_ids)
    assert len(prepare_frame(fr, 128, min_area_px=10**6).ids) == 0


def test_batch_indices_cover_each_frame_once_per_epoch_and_batches_stack():
    idx = [i for s in range(5) for i in batch_indices(s, 0, n_frames=10, batch_images=2, grad_accum=1, seed=3)]
    assert sorted(idx) == list(range(10))
    frames = [prepare_frame(f, 128) for f in toy_frames("train", 2)]
    b = make_batch(frames, PromptConfig(prompts_per_image=4), np.random.default_rng(0))
    assert b["masks"].shape == (2, 4, 128, 128) and b["depth"].shape == (2, 1, 128, 128)


def test_toy_dataset_is_deterministic_and_unknown_paths_fail():
    a, b = toy_frames("val", 2), toy_frames("val", 2)
    assert all(np.array_equal(x.rgb, y.rgb) and np.array_equal(x.depth, y.depth) for x, y in zip(a, b))
    assert not np.array_equal(toy_frames("train", 1)[0].rgb, a[0].rgb)
    assert len(load_frames("toy:3", split="test")) == 3
    with pytest.raises(DatasetError):
        load_frames("/nonexistent/dataset", split="train")

"""FrameScorer gives exactly the project's IoU and boundary F1 (backend.training.metrics) against the instance a
mask overlaps most, for many masks of one frame (what Engine.segment(score=True) uses per click)."""

from __future__ import annotations

import numpy as np
import pytest

from backend.evaluation.frame_scores import FrameScorer, disk
from backend.training.metrics import boundary_f1, iou


def _frame(h: int = 60, w: int = 80) -> np.ndarray:
    yy, xx = np.mgrid[:h, :w]
    inst = np.zeros((h, w), np.int32)
    inst[(xx - 20) ** 2 + (yy - 25) ** 2 < 150] = 1
    inst[5:30, 45:80] = 2  # touches the image border
    inst[50:60, 0:15] = 4  # ids need not be consecutive
    return inst


def test_disk_holds_the_offsets_within_the_radius():
    k = disk(2.0)
    assert k.shape == (5, 5) and k.sum() == 13 and k[0, 2] == 1 and k[0, 1] == 0


def test_scores_equal_the_metrics_of_the_most_overlapped_instance():
    inst = _frame()
    h, w = inst.shape
    scorer = FrameScorer(inst)
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[:h, :w]
    masks = [np.zeros((h, w), bool), inst == 2, np.ones((h, w), bool)]
    for _ in range(40):
        cx, cy, r = rng.uniform(0, w), rng.uniform(0, h), rng.uniform(1, 30)
        m = (xx - cx) ** 2 + (yy - cy) ** 2 < r * r
        masks.append(m ^ (rng.random((h, w)) < 0.03))
    for m in masks:
        s = scorer.score(m)
        overlap = np.bincount(inst[m], minlength=5)
        overlap[0] = 0
        k = int(np.argmax(overlap)) if overlap.max() > 0 else 1
        gt = inst == k
        assert s["instance_id"] == k
        assert s["iou"] == pytest.approx(iou(m, gt), abs=1e-12)
        assert s["boundary_f1"] == pytest.approx(boundary_f1(m, gt, tol_px=2.0)[0], abs=1e-12)


def test_unlabelled_frame_and_bad_shape():
    assert FrameScorer(np.zeros((4, 5), np.int32)).score(np.ones((4, 5), bool)) is None
    with pytest.raises(ValueError, match="shape"):
        FrameScorer(_frame()).score(np.ones((3, 3), bool))

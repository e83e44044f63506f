"""Prompt point and the reference segmenters on a real rendered frame."""

from __future__ import annotations

import numpy as np
import pytest

from backend.data.synthetic.render import render
from backend.errors import PromptError
from backend.grasping.segmenters import box_only, interior_point, make_segmenter, mask_iou, oracle

from .conftest import box_on_table, top_camera


def test_interior_point_is_farthest_from_the_boundary():
    m = np.zeros((40, 60), bool)
    m[10:31, 5:26] = True  # 21 x 21 square centred at (15, 20)
    assert interior_point(m) == (15.0, 20.0)
    m[:, 40:] = True  # a wider band touching the image border: the border counts as boundary
    x, y = interior_point(m)
    assert m[int(y), int(x)]
    with pytest.raises(PromptError):
        interior_point(np.zeros((4, 4), bool))


def test_oracle_and_box_only_on_a_render(ideal):
    scene = box_on_table()
    frame = render(scene, top_camera(scene), ideal, np.random.default_rng(0))
    gt = frame.instances == 1
    assert gt.sum() > 100
    pt = interior_point(gt)
    assert np.array_equal(oracle(frame, pt), gt)
    box = box_only(frame, pt)
    ys, xs = np.nonzero(gt)
    assert box.sum() == (ys.max() - ys.min() + 1) * (xs.max() - xs.min() + 1)
    assert np.all(box[gt])
    assert mask_iou(box, gt) < 1.0 and mask_iou(gt, gt) == 1.0
    assert not oracle(frame, (0.0, 0.0)).any()  # background under the point: empty mask
    assert make_segmenter("oracle") is oracle and make_segmenter("box-only") is box_only


def test_mask_iou():
    a = np.zeros((4, 4), bool)
    b = a.copy()
    assert mask_iou(a, b) == 1.0
    a[0, :2] = True
    b[0, 1:3] = True
    assert mask_iou(a, b) == pytest.approx(1 / 3)

"""J&F: perfect masks score 1, missing ones 0, a shifted square its known IoU; objects average after frames."""

import numpy as np
import pytest

from backend.sequences import jf_object, jf_sequence


def square(x, y, s=10, shape=(40, 50)):
    m = np.zeros(shape, bool)
    m[y:y + s, x:x + s] = True
    return m


def test_identical_masks_score_one_and_missing_ones_zero():
    gt = {1: [square(5, 5), square(6, 5)], 2: [square(20, 20), square(21, 21)]}
    assert jf_sequence(gt, gt).jf == pytest.approx(1.0)
    none = jf_sequence({}, gt)
    assert none.j == 0.0 and none.f == 0.0 and none.jf == 0.0


def test_a_shifted_square_gives_its_iou_and_objects_average_after_frames():
    gt = [square(5, 5), square(5, 5)]
    pred = [square(5, 5), square(10, 5)]  # frame 1: half overlap, IoU = 50 / 150
    o = jf_object(pred, gt, obj=3)
    assert o.j_frames == pytest.approx((1.0, 1 / 3)) and o.j == pytest.approx((1 + 1 / 3) / 2)
    assert o.f_frames[0] == 1.0 and 0.0 < o.f_frames[1] < 1.0
    s = jf_sequence({3: pred, 4: gt}, {3: gt, 4: gt})
    assert s.j == pytest.approx((o.j + 1.0) / 2) and s.jf == pytest.approx((s.j + s.f) / 2)
    assert s.to_dict()["objects"]["3"]["j"] == pytest.approx(o.j)


def test_absent_in_both_counts_as_perfect_and_frame_counts_must_match():
    empty = np.zeros((40, 50), bool)
    assert jf_object([empty], [empty]).jf == 1.0
    with pytest.raises(ValueError, match="frames"):
        jf_object([empty], [empty, empty])

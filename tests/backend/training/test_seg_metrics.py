"""IoU and boundary F1 with pixel and diagonal tolerances."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.training.metrics import boundary_f1, diagonal_tolerance, iou, mask_boundary


def _rect(h=40, w=50, y0=10, y1=30, x0=10, x1=40):
    m = np.zeros((h, w), bool)
    m[y0:y1, x0:x1] = True
    return m


def test_iou():
    a, b = _rect(), _rect(x0=25)
    assert iou(a, a) == 1.0 and iou(a, ~a) == 0.0
    assert iou(a, b) == pytest.approx((20 * 15) / (20 * 30))
    assert iou(np.zeros((3, 3), bool), np.zeros((3, 3), bool)) == 1.0


def test_boundary_is_one_pixel_inner_ring():
    b = mask_boundary(_rect())
    assert b.sum() == 2 * 20 + 2 * 30 - 4 and not b[15, 20]


def test_boundary_f1_tolerance():
    a, shifted = _rect(), _rect(x0=12, x1=42)  # moved 2 px right
    assert boundary_f1(a, a) == (1.0, 1.0, 1.0)
    assert boundary_f1(a, shifted, tol_px=2.0)[0] == 1.0
    f1, p, r = boundary_f1(a, shifted, tol_px=1.0)
    assert 0 < f1 < 1 and 0 < p < 1 and 0 < r < 1
    assert boundary_f1(a, np.zeros_like(a))[0] == 0.0
    assert diagonal_tolerance(480, 640) == pytest.approx(6.0)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 20), st.integers(0, 20), st.integers(1, 4))
def test_boundary_f1_is_symmetric(dx, dy, tol):
    a = _rect()
    b = _rect(y0=5 + dy, y1=25 + dy, x0=5 + dx, x1=30 + dx)
    fa, pa, ra = boundary_f1(a, b, tol_px=tol)
    fb, pb, rb = boundary_f1(b, a, tol_px=tol)
    assert fa == pytest.approx(fb) and pa == pytest.approx(rb) and ra == pytest.approx(pb)


def _full_frame_bf1(pred, gt, tol):
    """The definition on the whole frame (what the bounding-box computation must reproduce exactly)."""
    from scipy import ndimage

    bp, bg = mask_boundary(pred), mask_boundary(gt)
    if not bp.any() or not bg.any():
        return None
    p = float((ndimage.distance_transform_edt(~bg)[bp] <= tol).mean())
    r = float((ndimage.distance_transform_edt(~bp)[bg] <= tol).mean())
    return (0.0 if p + r == 0 else 2 * p * r / (p + r)), p, r


def _blob(rng, h, w):
    m = np.zeros((h, w), bool)
    for _ in range(rng.integers(1, 4)):  # a few overlapping rectangles and discs, some cut by the border
        y, x = rng.integers(-10, h + 10), rng.integers(-10, w + 10)
        r = rng.integers(2, 25)
        yy, xx = np.ogrid[:h, :w]
        m |= ((yy - y) ** 2 + (xx - x) ** 2 <= r * r) if rng.random() < 0.5 else \
            ((abs(yy - y) <= r) & (abs(xx - x) <= rng.integers(1, 30)))
    return m


def test_cropped_boundary_f1_and_interior_point_equal_the_full_frame_definitions():
    from scipy import ndimage

    from backend.models.prompt import farthest_interior_point

    rng = np.random.default_rng(0)
    checked = border = 0
    for _ in range(300):
        h, w = int(rng.integers(20, 90)), int(rng.integers(20, 90))
        a, b = _blob(rng, h, w), _blob(rng, h, w)
        if rng.random() < 0.3:
            b = np.roll(a, (int(rng.integers(-3, 4)), int(rng.integers(-3, 4))), axis=(0, 1))
        for tol in (1.0, 2.0, 4.5):
            want = _full_frame_bf1(a, b, tol)
            if want is not None:
                assert boundary_f1(a, b, tol_px=tol) == pytest.approx(want, abs=0), (tol, a.sum(), b.sum())
                checked += 1
        if a.any():
            dt = ndimage.distance_transform_edt(np.pad(a, 1))[1:-1, 1:-1]
            y, x = np.unravel_index(int(np.argmax(dt)), dt.shape)
            assert farthest_interior_point(a).tolist() == [x, y]
            border += bool(a[0].any() or a[-1].any() or a[:, 0].any() or a[:, -1].any())
    assert checked > 500 and border > 30  # many pairs compared, many masks cut by the image border

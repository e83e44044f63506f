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

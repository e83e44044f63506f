"""point_cloud / backproject / fit_intrinsics: geometry, validity, subsampling."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.data import CameraIntrinsics, RGBDFrame
from backend.data.pointcloud import backproject, fit_intrinsics, point_cloud
from tests.fixtures.datasets import make_scene, organized_xyz


def _frame(seed=0):
    t = make_scene(seed)
    return RGBDFrame(t.rgb, t.depth, t.K, t.objects), t


def test_points_reproject_to_their_pixels():
    f, t = _frame()
    pts, cols, pix = point_cloud(f)
    assert pts.dtype == np.float32 and cols.dtype == np.uint8 and pix.dtype == np.int32
    assert len(pts) == int((t.depth > 0).sum())  # only valid depth
    u = t.K.fx * pts[:, 0] / pts[:, 2] + t.K.cx
    v = t.K.fy * pts[:, 1] / pts[:, 2] + t.K.cy
    np.testing.assert_allclose(u, pix[:, 0], atol=1e-3)
    np.testing.assert_allclose(v, pix[:, 1], atol=1e-3)
    np.testing.assert_array_equal(pts[:, 2], t.depth[pix[:, 1], pix[:, 0]])
    np.testing.assert_array_equal(cols, t.rgb[pix[:, 1], pix[:, 0]])


def test_opencv_axes():
    K = CameraIntrinsics(10.0, 10.0, 1.0, 1.0, 3, 3)
    d = np.full((3, 3), 2.0, np.float32)
    pts, pix = backproject(d, K)
    right_down = pts[(pix[:, 0] == 2) & (pix[:, 1] == 2)][0]
    assert right_down[0] > 0 and right_down[1] > 0 and right_down[2] == 2.0  # +x right, +y down, +z forward


def test_stride_and_max_points_deterministic():
    f, t = _frame(1)
    full = point_cloud(f)[0]
    strided, _, pix = point_cloud(f, stride=2)
    assert (pix % 2 == 0).all() and len(strided) < len(full)
    a = point_cloud(f, max_points=100)
    b = point_cloud(f, max_points=100)
    assert len(a[0]) == 100 and np.array_equal(a[0], b[0])
    full_pix = point_cloud(f)[2]
    full_order = full_pix[:, 1] * f.width + full_pix[:, 0]
    idx = np.searchsorted(full_order, a[2][:, 1] * f.width + a[2][:, 0])  # rank of each kept point among all
    n = len(full_pix)
    assert idx[0] == 0 and set(np.diff(idx)) <= {n // 100, -(-n // 100)}  # evenly spread, in raster order
    assert len(point_cloud(f, max_points=10**6)[0]) == len(full)
    with pytest.raises(ValueError, match="stride"):
        point_cloud(f, stride=0)


def test_nan_and_zero_depth_skipped():
    K = CameraIntrinsics(10.0, 10.0, 1.0, 1.0, 3, 2)
    d = np.array([[0, np.nan, 1], [np.inf, -2, 3]], np.float32)
    pts, pix = backproject(d, K)
    assert pix.tolist() == [[2, 0], [2, 1]]


@settings(max_examples=25, deadline=None)
@given(fx=st.floats(20, 2000), fy=st.floats(20, 2000), cx=st.floats(-5, 70), cy=st.floats(-5, 50))
def test_fit_recovers_any_camera(fx, fy, cx, cy):
    K = CameraIntrinsics(fx, fy, cx, cy, 64, 48)
    t = make_scene(3, K=K)
    fit, rms = fit_intrinsics(organized_xyz(t.depth, K), 64, 48)
    assert fit.fx == pytest.approx(fx, rel=1e-4) and fit.fy == pytest.approx(fy, rel=1e-4)
    assert fit.cx == pytest.approx(cx, abs=1e-2) and fit.cy == pytest.approx(cy, abs=1e-2) and rms < 1e-2


def test_fit_rejects_empty_cloud():
    with pytest.raises(ValueError, match="valid points"):
        fit_intrinsics(np.full((12, 3), np.nan), 4, 3)

"""Pure picking maths: rays to pixels, image hits to pixels, screen rectangles to pixel masks."""

from __future__ import annotations

import numpy as np
import pytest

from backend.data.frame import CameraIntrinsics
from backend.data.pointcloud import backproject
from repsam_ui import picking
from repsam_ui.scene_panel import CAMERA_WXYZ


def _plane_and_box(w=64, h=48):
    K = CameraIntrinsics(60.0, 60.0, w / 2 - 0.5, h / 2 - 0.5, w, h)
    depth = np.full((h, w), 2.0, np.float32)
    depth[10:20, 30:40] = 1.0  # a box in front of the wall
    depth[0, 0] = 0  # a hole
    pts, px = backproject(depth, K)
    return K, depth, pts, px


@pytest.mark.parametrize("wxyz", [(1, 0, 0, 0), CAMERA_WXYZ, (0.7, 0.1, -0.5, 0.3)])
def test_quaternion_round_trip(wxyz):
    R = picking.quat_to_matrix(wxyz)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1)
    q = picking.matrix_to_quat(R)
    assert np.allclose(picking.quat_to_matrix(q), R, atol=1e-12)


def test_camera_frame_is_z_up():
    R = picking.quat_to_matrix(CAMERA_WXYZ)
    assert np.allclose(R @ [0, -1, 0], [0, 0, 1])  # camera up (-y) is world +z
    assert np.allclose(R @ [0, 0, 1], [0, 1, 0])  # camera forward is world +y


def test_ray_through_pixel_picks_that_pixel_in_a_posed_frame():
    K, depth, pts, px = _plane_and_box()
    wxyz, t = CAMERA_WXYZ, np.array([0.3, -0.2, 1.5])
    R = picking.quat_to_matrix(wxyz)
    for u, v in [(35, 15), (5, 40), (63, 0), (31, 23)]:
        d_cam = np.array([(u - K.cx) / K.fx, (v - K.cy) / K.fy, 1.0])
        o, d = picking.ray_to_local(t, R @ d_cam, wxyz, t)
        i = picking.pick_point(pts, o, d)
        assert picking.pixel_of_point(px, i) == (u, v)


def test_pick_takes_the_front_most_point_along_an_oblique_ray():
    K, depth, pts, px = _plane_and_box()
    box_point = pts[np.flatnonzero((px[:, 0] == 35) & (px[:, 1] == 15))[0]]
    eye = np.array([0.6, -0.4, -0.5])
    i = picking.pick_point(pts, eye, box_point - eye)
    assert np.isclose(pts[i, 2], 1.0)  # the box face, not the wall behind it
    x, y = picking.pixel_of_point(px, i)
    assert abs(x - 35) <= 1 and abs(y - 15) <= 1


def test_pick_misses_return_none():
    _, _, pts, _ = _plane_and_box()
    assert picking.pick_point(pts, [0, 0, 0], [0, 0, -1]) is None
    assert picking.pick_point(np.zeros((0, 3)), [0, 0, 0], [0, 0, 1]) is None


def test_image_hit_maps_corners_and_centre():
    o = np.array([0.0, 0.0, -1.0])
    pos, rw, rh, w, h = np.array([2.0, 0.5, 3.0]), 1.6, 1.2, 160, 120
    for (lx, ly), want in [((0, 0), (79.5, 59.5)), ((-0.8, -0.6), (0, 0)), ((0.8 - 1e-9, 0.6 - 1e-9), (159, 119)),
                           ((-0.8 + 0.005, 0.0), (0, 59.5))]:
        target = pos + [lx, ly, 0]
        hit = picking.ray_plane_hit(o, target - o, (1, 0, 0, 0), pos)
        assert np.allclose(hit, (lx, ly))
        assert np.allclose(picking.image_hit_to_pixel(hit, rw, rh, w, h), want, atol=1e-6)
    assert picking.image_hit_to_pixel((0.81, 0), rw, rh, w, h) is None
    assert picking.ray_plane_hit(o, [0, 0, -1], (1, 0, 0, 0), pos) is None  # pointing away


def test_rect_selects_the_pixels_inside_it_seen_from_the_depth_camera():
    K, depth, pts, px = _plane_and_box()
    R = picking.quat_to_matrix(CAMERA_WXYZ)
    pw = pts.astype(np.float64) @ R.T
    fov = 2 * np.arctan(K.height / (2 * K.fy))
    lo = ((30 - 0.0) / 64, (10 - 0.0) / 48)
    hi = ((40 - 0.0) / 64, (20 - 0.0) / 48)
    m = picking.rect_to_pixels(pw, px, lo, hi, cam_wxyz=CAMERA_WXYZ, cam_position=(0, 0, 0), fov=fov,
                               aspect=64 / 48, width=64, height=48)
    assert m[10:20, 30:40].all()
    assert m.sum() <= 12 * 12  # at most a one-pixel rim more
    assert picking.mask_bbox(m)[0] >= 29 and picking.mask_bbox(m)[2] <= 41
    assert picking.mask_bbox(np.zeros((3, 3), bool)) is None

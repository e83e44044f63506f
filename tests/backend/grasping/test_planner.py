"""The planner's maths on synthetic point clouds: widths, approach, obstacles, fallback and no-grasp."""

from __future__ import annotations

import numpy as np
import pytest

from backend.grasping.planner import GripperGeometry, PlannerConfig, estimate_normals, plan_grasp

SUPPORT = 0.0
EYE = np.array([0.3, 0.0, 0.5])


def box_surface(extents, center=(0.0, 0.0), yaw=0.0, n=3000, seed=0) -> np.ndarray:
    """Points on the top and the four sides of a box resting on z = 0 (what a camera above would see, and more)."""
    rng = np.random.default_rng(seed)
    ex, ey, ez = extents
    pts = []
    for _ in range(n):
        face = rng.integers(5)
        u, v = rng.uniform(-0.5, 0.5, 2)
        if face == 0:
            pts.append([u * ex, v * ey, ez])
        elif face in (1, 2):
            pts.append([(1 if face == 1 else -1) * ex / 2, u * ey, (v + 0.5) * ez])
        else:
            pts.append([u * ex, (1 if face == 3 else -1) * ey / 2, (v + 0.5) * ez])
    p = np.asarray(pts)
    c, s = np.cos(yaw), np.sin(yaw)
    p[:, :2] = p[:, :2] @ np.array([[c, s], [-s, c]]) + np.asarray(center)
    return p


def test_grasp_closes_across_the_narrow_side_from_above():
    pts = box_surface((0.10, 0.04, 0.06), yaw=0.4)
    g = plan_grasp(pts, np.zeros((0, 3)), support_z=SUPPORT, view_point=EYE, rng=np.random.default_rng(0))
    assert g is not None and g.method == "antipodal"
    assert g.width == pytest.approx(0.04, abs=0.006)
    narrow = np.array([-np.sin(0.4), np.cos(0.4), 0.0])  # the box's local y axis in the world
    assert abs(g.closing_axis @ narrow) > 0.95
    assert g.approach[2] < -0.95  # from above
    assert np.linalg.norm(g.position[:2]) < 0.02  # near the middle
    assert SUPPORT < g.position[2] < 0.06
    assert np.allclose(g.rotation.T @ g.rotation, np.eye(3), atol=1e-9) and np.linalg.det(g.rotation) > 0


def test_too_wide_object_has_no_grasp():
    pts = box_surface((0.12, 0.11, 0.05))
    assert plan_grasp(pts, np.zeros((0, 3)), support_z=SUPPORT, view_point=EYE, rng=np.random.default_rng(0)) is None


def test_empty_or_tiny_masks_give_no_grasp():
    rng = np.random.default_rng(0)
    assert plan_grasp(np.zeros((0, 3)), np.zeros((0, 3)), support_z=0.0, view_point=EYE, rng=rng) is None
    flat = np.c_[rng.uniform(-0.02, 0.02, (500, 2)), np.zeros(500)]  # only table points: dropped
    assert plan_grasp(flat, np.zeros((0, 3)), support_z=0.0, view_point=EYE, rng=rng) is None


def test_obstacles_beside_the_object_move_the_closing_axis():
    """A neighbour 1.5 cm beyond one narrow side blocks that finger: the planner closes the other way."""
    pts = box_surface((0.05, 0.045, 0.06))
    free = plan_grasp(pts, np.zeros((0, 3)), support_z=SUPPORT, view_point=EYE, rng=np.random.default_rng(1))
    c = free.closing_axis
    wall = box_surface((0.01, 0.12, 0.08), seed=2)
    # Put a wall parallel to the pads, just outside the finger on the +closing side.
    yaw = np.arctan2(c[1], c[0])
    rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    wall[:, :2] = (wall[:, :2] + [0.05 / 2 + 0.018, 0.0]) @ rot.T
    blocked = plan_grasp(pts, wall, support_z=SUPPORT, view_point=EYE, rng=np.random.default_rng(1))
    assert blocked is not None
    assert abs(blocked.closing_axis @ c) < 0.5
    assert blocked.obstacle_points <= 3


def test_same_input_same_grasp():
    pts = box_surface((0.06, 0.05, 0.04))
    a = plan_grasp(pts, np.zeros((0, 3)), support_z=SUPPORT, view_point=EYE, rng=np.random.default_rng(5))
    b = plan_grasp(pts, np.zeros((0, 3)), support_z=SUPPORT, view_point=EYE, rng=np.random.default_rng(5))
    assert a.to_dict() == b.to_dict()


def test_pca_fallback_when_no_antipodal_candidate_fits():
    """A thin flat-topped disc seen only from the top: its outline still fits, so the fallback grasps it."""
    rng = np.random.default_rng(0)
    r = np.sqrt(rng.uniform(0, 1, 800)) * 0.025
    t = rng.uniform(0, 2 * np.pi, 800)
    top = np.c_[r * np.cos(t), r * np.sin(t), np.full(800, 0.02)]
    cfg = PlannerConfig(n_candidates=40, w_antipodal=1.0)
    g = plan_grasp(top, np.zeros((0, 3)), support_z=SUPPORT, view_point=EYE, rng=rng, config=cfg)
    assert g is not None
    assert g.width == pytest.approx(0.05, abs=0.008)
    assert g.approach[2] < -0.95


def test_normals_of_a_plane_face_the_viewer():
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(-0.05, 0.05, (300, 2)), np.zeros(300)]
    n = estimate_normals(pts, np.array([0.0, 0.0, 1.0]))
    assert np.all(n[:, 2] > 0.99)
    n = estimate_normals(pts, np.array([0.0, 0.0, -1.0]))
    assert np.all(n[:, 2] < -0.99)


def test_geometry_validation():
    with pytest.raises(ValueError, match="max_width"):
        GripperGeometry(max_width=0.0)
    with pytest.raises(ValueError, match="n_candidates"):
        PlannerConfig(n_candidates=0)


def test_silhouette_proxy_recovers_position_width_and_height():
    """Rays through the silhouette of a 6 cm wide, 10 cm tall cylinder at (0.1, 0.05) seen from 45 degrees."""
    import trimesh

    from backend.data.synthetic.raycast import Raycaster

    cyl = trimesh.creation.cylinder(radius=0.03, height=0.10, sections=48)
    cyl.apply_translation([0.1, 0.05, 0.05])
    eye = np.array([0.1 - 0.5, 0.05, 0.5])
    u, v = np.meshgrid(np.linspace(-0.25, 0.25, 200), np.linspace(-0.25, 0.25, 200))
    fwd = np.array([0.5, 0.0, -0.45]) / np.linalg.norm([0.5, 0.0, -0.45])
    right, up = np.array([0.0, -1.0, 0.0]), np.cross(np.array([0.0, -1.0, 0.0]), fwd)
    dirs = fwd + u.reshape(-1, 1) * right + v.reshape(-1, 1) * up
    hit = Raycaster([cyl]).cast(np.tile(eye, (len(dirs), 1)), dirs).hit
    from backend.grasping.planner import silhouette_proxy

    pts = silhouette_proxy(eye, dirs[hit], support_z=0.0)
    assert pts is not None
    centre = pts[:, :2].mean(axis=0)
    assert np.linalg.norm(centre - [0.1, 0.05]) < 0.015
    width = pts[:, 1].max() - pts[:, 1].min()
    assert width == pytest.approx(0.06, abs=0.01)
    assert pts[:, 2].max() == pytest.approx(0.10, abs=0.03)
    g = plan_grasp(pts, np.zeros((0, 3)), support_z=0.0, view_point=eye, rng=np.random.default_rng(0))
    assert g is not None and g.width == pytest.approx(0.06, abs=0.012)

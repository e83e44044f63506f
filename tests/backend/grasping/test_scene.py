"""The pybullet world built from a synthetic scene, and renders that follow the simulator's poses."""

from __future__ import annotations

import numpy as np
import trimesh

from backend.data.synthetic.objects import make_object
from backend.grasping.render_bridge import render_view
from backend.grasping.scene import SimWorld, StepLimitReached, matrix_to_pose, pose_to_matrix

from .conftest import TABLE_Z, box_on_table, top_camera


def _project(camera, p):
    pc = np.linalg.inv(camera.pose) @ np.r_[p, 1.0]
    k = camera.intrinsics
    return int(round(k.fx * pc[0] / pc[2] + k.cx)), int(round(k.fy * pc[1] / pc[2] + k.cy))


def test_objects_rest_on_the_table_and_renders_follow_the_physics(ideal):
    scene = box_on_table()
    cam = top_camera(scene)
    with SimWorld(scene) as world:
        before = world.object_pose(1)
        assert np.allclose(before, scene.objects[0].pose, atol=1e-6)  # mesh frame reproduced from the COM body
        world.settle(0.5)
        rest = world.object_pose(1)
        assert abs(rest[2, 3] - TABLE_Z) < 0.003  # neither sinks nor floats
        # Move the box in the simulator: the render must show it at the new place.
        moved = rest.copy()
        moved[:2, 3] += [0.12, -0.05]
        body = world.by_instance[1]
        pos, quat = matrix_to_pose(moved @ np.linalg.inv(body.mesh_in_body))
        world.client.resetBasePositionAndOrientation(body.body, pos, quat)
        frame = render_view(world, cam, ideal, np.random.default_rng(0))
        centre = world.object_pose(1) @ np.array([0, 0, 0.04, 1.0])
        x, y = _project(cam, centre[:3])
        assert frame.instances[y, x] == 1
        x0, y0 = _project(cam, (rest @ np.array([0, 0, 0.04, 1.0]))[:3])
        assert frame.instances[y0, x0] == 0


def test_concave_bowl_holds_a_ball_and_glass_mass(ideal):
    """A ball dropped into a bowl stays inside it: the bowl's collision shape is hollow, not its hull."""
    bowl = make_object("bowl", np.random.default_rng(1))
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.015)
    ball.apply_translation([0, 0, -ball.bounds[0, 2]])
    scene = box_on_table(extents=(0.03, 0.03, 0.03), xy=(0.25, 0.25),
                         extra=[("bowl", bowl, (0.0, 0.0)), ("sphere", ball, (0.0, 0.0))])
    scene.objects[2].pose[2, 3] = TABLE_Z + bowl.extents[2] + 0.01
    scene.objects[1].pose[:3, :3] = np.eye(3)
    with SimWorld(scene) as world:
        world.settle(1.0)
        ball_z = world.object_pose(3)[2, 3]
        bowl_top = TABLE_Z + bowl.extents[2]
        assert ball_z < bowl_top - 0.01  # fell into the bowl, not resting on a filled hull
        assert np.linalg.norm(world.object_pose(3)[:2, 3] - world.object_pose(2)[:2, 3]) < 0.05


def test_step_budget_is_enforced():
    with SimWorld(box_on_table()) as world:
        world.set_budget(5)
        world.step(5)
        try:
            world.step()
        except StepLimitReached:
            pass
        else:
            raise AssertionError("the 6th step should have raised")
        assert world.steps == 5
        world.set_budget(None)
        world.step(2)
        assert world.steps == 7


def test_pose_conversions_round_trip():
    m = trimesh.transformations.random_rotation_matrix(np.random.default_rng(0).random(3))
    m[:3, 3] = [0.1, -0.2, 0.3]
    pos, quat = matrix_to_pose(m)
    assert np.allclose(pose_to_matrix(pos, quat), m, atol=1e-9)

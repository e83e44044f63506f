"""Shared pieces of the grasping tests: a single box on a table, seen by a small ideal camera."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from backend.data.synthetic.scene import Scene, SceneObject, Support
from backend.data.synthetic.sensor import Camera, SensorConfig, camera_model, look_at
from backend.data.synthetic.shading import Light, Material
from backend.grasping.config import TrialConfig

TABLE_Z = 0.75


def box_on_table(extents=(0.05, 0.07, 0.08), *, xy=(0.0, 0.0), yaw: float = 0.3, extra: list | None = None) -> Scene:
    """A table (top at TABLE_Z) with one box resting on it, plus optional (family, mesh, xy) extras."""
    top = trimesh.creation.box(extents=[1.2, 0.9, 0.03])
    top.apply_translation([0, 0, TABLE_Z - 0.015])
    supports = [Support("table", top, Material("table", (0.4, 0.3, 0.2)))]
    items = [("box", trimesh.creation.box(extents=extents), xy)] + list(extra or [])
    objects = []
    for i, (family, mesh, (x, y)) in enumerate(items, start=1):
        mesh = mesh.copy()
        mesh.apply_translation([0, 0, -mesh.bounds[0, 2]])
        pose = trimesh.transformations.rotation_matrix(yaw * i, [0, 0, 1])
        pose[:3, 3] = [x, y, TABLE_Z + 0.001]
        objects.append(SceneObject(i, family, i, mesh, pose, Material("cardboard_print", (0.8, 0.2, 0.1))))
    return Scene(objects, supports, [Light((0.3, 0.2, TABLE_Z + 1.2), 0.8)], target=np.array([0.0, 0.0, TABLE_Z + 0.03]))


def top_camera(scene: Scene, *, width: int = 160, height: int = 120) -> Camera:
    model = camera_model("realsense_d435")
    eye = scene.target + np.array([0.35, 0.05, 0.45])
    return Camera(model.intrinsics(width, height), look_at(eye, scene.target), model)


@pytest.fixture
def fast_cfg() -> TrialConfig:
    """Floating hand, tiny images, short hold: a trial in about a second."""
    return TrialConfig(robot="floating", image_width=160, image_height=120, sensor_noise=False, hold_s=1.0,
                       settle_s=0.3)


@pytest.fixture
def ideal() -> SensorConfig:
    return SensorConfig.ideal()

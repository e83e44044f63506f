"""Render what the trial's camera sees with the project's synthetic renderer, at the simulator's poses.

The renderer, sensor noise and transparency model are those of the synthetic domains
(`backend.data.synthetic.render.render`), so a model meets the domain it is evaluated on; the instance ground
truth (visible masks, unoccluded silhouettes) comes from the same render.
"""

from __future__ import annotations

import numpy as np

from backend.data.frame import RGBDFrame
from backend.data.synthetic.render import render
from backend.data.synthetic.sensor import Camera, SensorConfig
from backend.grasping.scene import SimWorld

__all__ = ["render_view", "sensor_config"]


def sensor_config(domain_sensor: SensorConfig, *, noise: bool) -> SensorConfig:
    """The domain's sensor model, or the ideal sensor when `noise` is False (tests)."""
    return domain_sensor if noise else SensorConfig.ideal()


def render_view(world: SimWorld, camera: Camera, sensor: SensorConfig, rng: np.random.Generator, *,
                full_masks: bool = False) -> RGBDFrame:
    """One RGB-D frame of the world as it is now (robot not drawn), with ground truth in `frame.meta`.

    Args:
        world: the simulator; its objects' current poses are drawn.
        camera: intrinsics + 4x4 camera-to-world pose + sensor model.
        sensor: which sensor effects to simulate.
        rng: the sensor's randomness (seed it from the trial: same trial -> same noise for every model).
        full_masks: also the unoccluded silhouettes (`meta["full_masks"]`), to judge how visible a target is.
    """
    return render(world.scene(), camera, sensor, rng, full_masks=full_masks)

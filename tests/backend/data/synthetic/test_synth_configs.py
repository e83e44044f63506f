"""Configs of the synthetic domains: validation names the field, JSON round-trips, camera models rescale."""

from __future__ import annotations

import json

import numpy as np
import pytest

from backend.data.synthetic.domains import DOMAINS, DomainConfig, domain_config
from backend.data.synthetic.objects import CLASS_IDS, FAMILIES, make_object
from backend.data.synthetic.sensor import CAMERA_MODELS, SensorConfig, camera_model, look_at
from backend.data.synthetic.shading import Material


@pytest.mark.parametrize("name", sorted(DOMAINS))
def test_domain_presets_round_trip_json(name):
    cfg = DOMAINS[name]
    back = DomainConfig.from_json(cfg.to_json())
    assert back == cfg
    assert json.loads(back.to_json()) == json.loads(cfg.to_json())


@pytest.mark.parametrize(
    "field, value",
    [("layout", "coco"), ("camera", "kinect9"), ("n_objects", (5, 2)), ("families", ("box", "spaceship")),
     ("transparent_fraction", 1.5), ("distance", (2.0, 1.0)), ("frames_per_scene", 0), ("trajectory", "spiral"),
     ("object_scale", (0.0, 1.0)), ("elevation_deg", (10.0, 120.0))],
)
def test_domain_config_validation_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        domain_config("clutter", **{field: value})


def test_bop_layout_needs_a_model_library():
    with pytest.raises(ValueError, match="model_library"):
        domain_config("textureless", model_library=0)


def test_sensor_and_material_round_trip_and_validate():
    s = SensorConfig(sigma_base=0.001, edge_width=3, transparent_modes=(1.0, 0.0, 0.0))
    assert SensorConfig.from_json(s.to_json()) == s
    ideal = SensorConfig.ideal()
    assert not ideal.axial_noise and not ideal.stereo_shadow and ideal.rgb_noise == 0 and ideal.speckle_prob == 0
    with pytest.raises(ValueError, match="edge_dropout_prob"):
        SensorConfig(edge_dropout_prob=2.0)
    with pytest.raises(ValueError, match="unknown field"):
        SensorConfig.from_dict({"axial_noize": True})
    m = Material("can", (0.5, 0.5, 0.5), "blocks", band=(0.01, 0.1), transparent=False)
    assert Material.from_json(m.to_json()) == m
    with pytest.raises(ValueError, match="albedo"):
        Material(albedo=(2.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="texture"):
        Material(texture="plaid")


@pytest.mark.parametrize("name", sorted(CAMERA_MODELS))
def test_camera_models_keep_focal_ratio_and_centre(name):
    m = camera_model(name)
    k = m.intrinsics(640, 480)
    assert (k.width, k.height) == (640, 480)
    assert k.fx / k.fy == pytest.approx(m.fx / m.fy)
    assert abs(k.cx - 319.5) < 15 and abs(k.cy - 239.5) < 15  # principal point near the centre
    half = m.intrinsics(320, 240)
    assert half.fx == pytest.approx(k.fx / 2)


def test_look_at_points_the_optical_axis_at_the_target():
    eye, target = np.array([0.5, -0.4, 1.2]), np.array([0.0, 0.1, 0.7])
    pose = look_at(eye, target, roll=0.3)
    z = pose[:3, 2]
    assert np.allclose(z, (target - eye) / np.linalg.norm(target - eye))
    assert np.allclose(pose[:3, :3].T @ pose[:3, :3], np.eye(3), atol=1e-9)
    assert np.linalg.det(pose[:3, :3]) == pytest.approx(1.0)
    down = look_at(np.array([0, 0, 1.0]), np.zeros(3))  # straight down is handled
    assert np.allclose(down[:3, 2], [0, 0, -1])


@pytest.mark.parametrize("family", FAMILIES)
def test_every_family_is_a_plausible_watertight_object(family):
    mesh = make_object(family, np.random.default_rng(3))
    again = make_object(family, np.random.default_rng(3))
    assert np.array_equal(mesh.vertices, again.vertices)
    lo, hi = mesh.bounds
    assert lo[2] == pytest.approx(0.0, abs=1e-9)
    assert np.allclose((lo[:2] + hi[:2]) / 2, 0.0, atol=1e-9)
    assert 0.005 < mesh.extents.max() < 0.35  # tabletop-sized, metres
    assert mesh.volume > 0
    assert CLASS_IDS[family] == FAMILIES.index(family) + 1
    if family not in ("mug",):  # the mug is body + handle, two closed components
        assert mesh.is_watertight

"""The renderer and sensor model: geometry-consistent masks and depth, the z^2 noise law, transparency."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import trimesh

from backend.data.synthetic.builder import build_scene, camera_path
from backend.data.synthetic.domains import domain_config
from backend.data.synthetic.render import SceneRaycaster, render
from backend.data.synthetic.scene import Scene, SceneObject, Support
from backend.data.synthetic.sensor import Camera, SensorConfig, axial_sigma, camera_model, look_at
from backend.data.synthetic.shading import Light, Material

W, H = 160, 120


def _scene_and_camera(domain: str, seed: int):
    cfg = domain_config(domain)
    rng = np.random.default_rng(seed)
    scene = build_scene(cfg, rng)
    cam = camera_path(cfg, scene, rng, 1, width=W, height=H)[0]
    return cfg, scene, cam


def _plane_scene(z: float) -> tuple[Scene, Camera]:
    """A large flat floor seen straight down from height z."""
    floor = trimesh.creation.box(extents=[40.0, 40.0, 0.02])
    floor.apply_translation([0, 0, -0.01])
    scene = Scene([], [Support("floor", floor, Material())], [Light((0.0, 0.0, 3.0))])
    model = camera_model("realsense_d435")
    cam = Camera(model.intrinsics(W, H), look_at(np.array([0.0, 0.0, z]), np.zeros(3)), model)
    return scene, cam


def test_plane_depth_is_exact_with_an_ideal_sensor():
    scene, cam = _plane_scene(1.25)
    f = render(scene, cam, SensorConfig.ideal(), np.random.default_rng(0))
    assert np.allclose(f.depth, 1.25, atol=1e-5)
    assert np.allclose(f.meta["depth_gt"], 1.25, atol=1e-5)
    assert np.allclose(f.meta["normals"][..., 2], -1.0, atol=1e-4)  # facing the camera (camera frame)
    assert f.instance_ids.size == 0 and (f.semantic == 0).all()


def test_axial_noise_std_follows_the_z_squared_law():
    s0, s2 = 0.0008, 0.003
    cfg = replace(SensorConfig.ideal(), axial_noise=True, sigma_base=s0, sigma_quad=s2)
    zs = np.array([0.5, 1.0, 1.5, 2.0, 2.5])
    stds = []
    for i, z in enumerate(zs):
        scene, cam = _plane_scene(float(z))
        d = render(scene, cam, cfg, np.random.default_rng(i)).depth
        assert abs(d.mean() - z) < 4 * axial_sigma(z, s0, s2) / np.sqrt(d.size) + 1e-6  # unbiased
        stds.append(d.std())
    stds = np.array(stds)
    assert np.allclose(stds, axial_sigma(zs, s0, s2), rtol=0.03)
    # Fit sigma = a + b z^2: recovers the coefficients, and the quadratic term is what grows.
    b, a = np.polyfit(zs**2, stds, 1)
    assert b == pytest.approx(s2, rel=0.05) and a == pytest.approx(s0, abs=3e-4)


def test_masks_match_rendered_geometry():
    cfg, scene, cam = _scene_and_camera("clutter", 5)
    f = render(scene, cam, SensorConfig.ideal(), np.random.default_rng(0), full_masks=True)
    placed = {o.instance_id: o for o in scene.objects}
    assert set(f.instance_ids.tolist()) <= set(placed)  # every id in the mask is a placed object
    # Back-project labelled pixels with the true depth: they lie on that object's surface.
    k, pose = f.intrinsics, f.meta["camera_pose"]
    rng = np.random.default_rng(1)
    for i in f.instance_ids:
        v, u = np.nonzero(f.instances == i)
        pick = rng.choice(len(u), size=min(25, len(u)), replace=False)
        z = f.meta["depth_gt"][v[pick], u[pick]]
        pc = np.c_[(u[pick] - k.cx) / k.fx * z, (v[pick] - k.cy) / k.fy * z, z]
        pw = pc @ pose[:3, :3].T + pose[:3, 3]
        _, dist, _ = trimesh.proximity.closest_point(placed[i].world_mesh(), pw)
        assert dist.max() < 2e-3, f"instance {i}: pixels {dist.max() * 1000:.1f} mm off its mesh"
        assert f.semantic[v[0], u[0]] == placed[i].class_id
    # Visible objects have masks: an object whose unoccluded silhouette is in view and that is not hidden
    # behind others (no other instance covers its silhouette) has its whole silhouette labelled.
    checked = 0
    for iid, full in f.meta["full_masks"].items():
        assert not ((f.instances == iid) & ~full).any()  # visible part lies inside the full silhouette
        covered_by_others = np.isin(f.instances[full], [j for j in placed if j != iid]).mean() if full.any() else 1
        if full.sum() > 20 and covered_by_others == 0:
            assert ((f.instances == iid) == full)[full].all()
            checked += 1
    assert checked > 0
    # The support and background are 0.
    assert (f.instances[f.meta["background_labels"] > 0] == 0).all()


def test_transparent_depth_is_corrupted_only_on_transparent_pixels():
    cfg, scene, cam = _scene_and_camera("transparent", 2)
    assert scene.has_transparent
    sensor = replace(cfg.sensor, edge_dropout=False, grazing_dropout=False, speckle_prob=0.0, stereo_shadow=False,
                     disparity_quantization=False)
    f = render(scene, cam, sensor, np.random.default_rng(0))
    glass = f.meta["transparent_mask"]
    gt = f.meta["depth_gt"]
    assert glass.sum() > 200
    corrupted = (f.depth == 0) | (np.abs(f.depth - gt) > 0.005)
    assert corrupted[glass].mean() > 0.9
    opaque = ~glass & (gt > 0) & (gt < camera_model(cfg.camera).max_depth)
    s0, s2 = sensor.sigmas(camera_model(cfg.camera))
    err = np.abs(f.depth - gt)[opaque]
    assert (err < 5 * axial_sigma(gt[opaque], s0, s2)).mean() > 0.999
    # RGB through glass is the refracted, tinted background with highlights, not a flat colour.
    assert f.rgb[glass].std(axis=0).mean() > 8.0


def test_ideal_sensor_has_no_holes_and_real_sensor_has_edge_holes():
    cfg, scene, cam = _scene_and_camera("tabletop", 4)
    rc = SceneRaycaster(scene)
    ideal = render(scene, cam, replace(SensorConfig.ideal(), range_limits=False), np.random.default_rng(0), raycaster=rc)
    real = render(scene, cam, cfg.sensor, np.random.default_rng(0), raycaster=rc)
    gt = ideal.meta["depth_gt"]
    assert ((ideal.depth > 0) == (gt > 0)).all()
    holes = (real.depth == 0) & (gt > 0)
    assert 0.0 < holes.mean() < 0.3
    edge = np.zeros_like(gt, bool)
    edge[:, 1:] |= np.abs(np.diff(gt, axis=1)) > 0.03
    assert holes[edge].mean() > holes[~edge].mean()  # holes concentrate at depth edges


def test_render_is_deterministic_and_sensor_rng_matters():
    _, scene, cam = _scene_and_camera("bin", 1)
    rc = SceneRaycaster(scene)
    a = render(scene, cam, SensorConfig(), np.random.default_rng(7), raycaster=rc)
    b = render(scene, cam, SensorConfig(), np.random.default_rng(7), raycaster=rc)
    c = render(scene, cam, SensorConfig(), np.random.default_rng(8), raycaster=rc)
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)
    assert not np.array_equal(a.depth, c.depth)
    assert np.array_equal(a.instances, c.instances)


def test_a_scene_from_foreign_poses_renders():
    """The physics-simulator path: a Scene built by hand from object poses renders with the same model."""
    floor = trimesh.creation.box(extents=[2.0, 2.0, 0.02])
    floor.apply_translation([0, 0, -0.01])
    can = trimesh.creation.cylinder(radius=0.04, height=0.12, sections=32)
    pose = np.eye(4)
    pose[:3, 3] = [0.0, 0.0, 0.06]
    glass = Material("glass", transparent=True, depth_mode="missing")
    scene = Scene([SceneObject(1, "glass", 5, can, pose, glass)], [Support("table", floor, Material())],
                  [Light((0.3, 0.2, 1.5))])
    model = camera_model("realsense_d415")
    cam = Camera(model.intrinsics(W, H), look_at(np.array([0.4, 0.0, 0.5]), np.array([0.0, 0.0, 0.06])), model)
    f = render(scene, cam, replace(SensorConfig.ideal(), transparent_depth=True), np.random.default_rng(0))
    m = f.instances == 1
    assert m.sum() > 100
    assert (f.depth[m] == 0).all() and (f.meta["depth_gt"][m] > 0).all()  # depth_mode="missing"


def test_the_miss_id_is_open3ds_and_open3d_loads_only_with_a_raycaster():
    """raycast.INVALID_ID is written down so that importing the synthetic package does not import open3d."""
    import subprocess
    import sys

    import open3d

    from backend.data.synthetic.raycast import INVALID_ID

    assert INVALID_ID == int(open3d.t.geometry.RaycastingScene.INVALID_ID)
    code = ("import sys; import backend.data.synthetic, backend.training.data; assert 'open3d' not in sys.modules; "
            "from backend.data.synthetic.raycast import Raycaster; Raycaster([]); assert 'open3d' in sys.modules")
    assert subprocess.run([sys.executable, "-c", code], capture_output=True).returncode == 0

"""Synthetic labelled RGB-D data: six robotic target domains and the natural-image source domain.

Scene description (`scene.Scene`: meshes, poses, materials, lights) is kept apart from rendering
(`render.render(scene, camera, sensor_cfg, rng) -> RGBDFrame`), so a physics simulator's object poses can be
rendered with the same sensor and transparency model. `generate(domain, n, out, seed=...)` writes a dataset that
`backend.data.open_dataset` reads; `ensure_demo(root)` keeps the studio's small demo set.

CLI: `python -m backend.data.synthetic --domain transparent --n 200 --out datasets/synth/transparent --seed 0`.
"""

from backend.data.synthetic.domains import ALL_DOMAINS, DOMAINS, ROBOTIC_DOMAINS, DomainConfig, domain_config
from backend.data.synthetic.generate import DEMO_FRAMES, GENERATOR_VERSION, ensure_demo, generate, is_complete
from backend.data.synthetic.render import SceneRaycaster, render
from backend.data.synthetic.scene import Scene, SceneObject, Support
from backend.data.synthetic.sensor import CAMERA_MODELS, Camera, CameraModel, SensorConfig, camera_model, look_at
from backend.data.synthetic.shading import Light, Material

__all__ = [
    "ALL_DOMAINS", "DOMAINS", "ROBOTIC_DOMAINS", "DomainConfig", "domain_config",
    "DEMO_FRAMES", "GENERATOR_VERSION", "ensure_demo", "generate", "is_complete",
    "SceneRaycaster", "render", "Scene", "SceneObject", "Support",
    "CAMERA_MODELS", "Camera", "CameraModel", "SensorConfig", "camera_model", "look_at", "Light", "Material",
]

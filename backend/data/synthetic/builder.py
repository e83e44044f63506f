"""Build the scenes and camera paths of a domain: supports (table, floor, bin, room), materials, objects.

All randomness comes from the generator passed in, so (domain config, rng state) fixes the scene.
"""

from __future__ import annotations

import colorsys

import numpy as np
import trimesh

from backend.data.synthetic.domains import DomainConfig
from backend.data.synthetic.objects import CLASS_IDS, TRANSPARENT_CAPABLE, can_lie_down, make_object
from backend.data.synthetic.scene import Scene, SceneObject, Support, place_objects, rest_rotation
from backend.data.synthetic.sensor import Camera, camera_model, look_at
from backend.data.synthetic.shading import Light, Material

__all__ = ["build_supports", "object_material", "model_library", "build_scene", "camera_path"]


def _hsv(h: float, s: float, v: float) -> tuple[float, float, float]:
    return tuple(float(c) ** 2.2 for c in colorsys.hsv_to_rgb(h % 1.0, s, v))  # sRGB-ish -> linear


def _box_at(extents, center) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(center)
    return m


def build_supports(kind: str, rng: np.random.Generator, *, textureless: bool = False) -> tuple[list[Support], float, str]:
    """The static geometry of a scene: a room (floor + 4 walls) and a table or a bin.

    Returns:
        (supports, height of the surface objects rest on (m), support kind "table" | "floor" | "bin").
    """
    seed = int(rng.integers(1 << 30))
    floor_mat = [
        Material("floor_tiles", _hsv(rng.uniform(0.05, 0.12), 0.15, rng.uniform(0.55, 0.8)), "tiles",
                 (0.25, 0.25, 0.25), texture_scale=rng.uniform(0.25, 0.45), texture_seed=seed, specular=0.15),
        Material("carpet", _hsv(rng.uniform(0, 1), rng.uniform(0.1, 0.4), rng.uniform(0.3, 0.55)), "noise",
                 _hsv(rng.uniform(0, 1), 0.2, 0.25), texture_scale=0.01, texture_seed=seed, specular=0.02),
        Material("parquet", _hsv(0.08, 0.5, 0.6), "wood", _hsv(0.07, 0.6, 0.35), texture_scale=0.05,
                 texture_seed=seed, specular=0.25),
    ][int(rng.integers(3))]
    wall_mat = Material("wall", _hsv(rng.uniform(0, 1), rng.uniform(0.0, 0.15), rng.uniform(0.75, 0.92)), "noise",
                        _hsv(0.1, 0.05, 0.7), texture_scale=0.3, texture_seed=seed + 1, specular=0.02)
    room = 2.6
    supports = [Support("floor", _box_at([2 * room, 2 * room, 0.02], [0, 0, -0.01]), floor_mat)]
    for sx, sy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        ext = [0.02, 2 * room, 2.6] if sx else [2 * room, 0.02, 2.6]
        supports.append(Support("wall", _box_at(ext, [sx * room, sy * room, 1.3]), wall_mat))
    if kind == "floor_or_table":
        kind = "table" if rng.random() < 0.65 else "floor"
    if kind == "floor":
        return supports, 0.0, "floor"
    if kind == "bin":
        table_h = rng.uniform(0.0, 0.7) if rng.random() < 0.5 else 0.0
        if table_h > 0:
            supports.append(Support("table", _box_at([1.0, 0.8, 0.04], [0, 0, table_h - 0.02]),
                                    Material("table", (0.3, 0.3, 0.32), "noise", (0.2, 0.2, 0.22), texture_scale=0.05)))
        ix, iy, wall_h, t = rng.uniform(0.42, 0.55), rng.uniform(0.32, 0.42), rng.uniform(0.12, 0.2), 0.012
        bin_mat = Material("bin_plastic", _hsv(rng.choice([0.6, 0.0, 0.08, 0.55]), rng.uniform(0.0, 0.6),
                           rng.uniform(0.15, 0.55)), "noise", (0.05, 0.05, 0.06), texture_scale=0.08,
                           texture_seed=seed + 2, specular=0.3, shininess=40)
        z0 = table_h
        parts = [_box_at([ix + 2 * t, iy + 2 * t, t], [0, 0, z0 + t / 2])]
        parts += [_box_at([t, iy + 2 * t, wall_h], [s * (ix + t) / 2, 0, z0 + wall_h / 2]) for s in (-1, 1)]
        parts += [_box_at([ix, t, wall_h], [0, s * (iy + t) / 2, z0 + wall_h / 2]) for s in (-1, 1)]
        supports.append(Support("bin", trimesh.util.concatenate(parts), bin_mat))
        return supports, z0 + t, "bin"
    height, lx, ly = rng.uniform(0.70, 0.78), rng.uniform(1.0, 1.6), rng.uniform(0.7, 1.0)
    if kind == "plain_table" or textureless:
        v = rng.uniform(0.15, 0.4)
        mat = Material("plain_table", (v, v, v * 1.02), "noise", (v * 0.8, v * 0.8, v * 0.8), texture_scale=0.2,
                       texture_seed=seed + 3, specular=0.1)
    elif rng.random() < 0.6:
        mat = Material("wood_table", _hsv(rng.uniform(0.06, 0.1), rng.uniform(0.4, 0.6), rng.uniform(0.55, 0.8)),
                       "wood", _hsv(0.07, 0.65, rng.uniform(0.3, 0.45)), texture_scale=rng.uniform(0.03, 0.06),
                       texture_seed=seed + 3, specular=0.3, shininess=25)
    else:
        mat = Material("laminate_table", _hsv(rng.uniform(0, 1), rng.uniform(0, 0.25), rng.uniform(0.6, 0.95)),
                       "noise", _hsv(0.1, 0.05, 0.6), texture_scale=0.02, texture_seed=seed + 3, specular=0.2)
    top = _box_at([lx, ly, 0.03], [0, 0, height - 0.015])
    legs = [_box_at([0.05, 0.05, height - 0.03], [sx * (lx / 2 - 0.06), sy * (ly / 2 - 0.06), (height - 0.03) / 2])
            for sx in (-1, 1) for sy in (-1, 1)]
    supports.append(Support("table", trimesh.util.concatenate([top, *legs]), mat))
    return supports, height, "table"


def object_material(family: str, rng: np.random.Generator, *, transparent: bool, textureless: bool, height: float) -> Material:
    """A plausible material for one object of `family` (height: the mesh's height in metres)."""
    seed = int(rng.integers(1 << 30))
    if textureless:
        g = rng.uniform(0.5, 0.92)
        shift = rng.uniform(-0.015, 0.015)
        return Material("matte_part", (g, g + shift, g - shift), specular=rng.uniform(0.1, 0.3), shininess=20)
    if transparent:
        tint = _hsv(rng.uniform(0, 1), rng.uniform(0.0, 0.25), 1.0) if rng.random() < 0.5 else (0.9, 0.95, 0.97)
        solid = family in ("sphere", "convex", "box", "cylinder")
        return Material("glass" if rng.random() < 0.5 else "clear_plastic", (0.9, 0.9, 0.9), tint=tint,
                        transparent=True, ior=rng.uniform(1.42, 1.55), specular=1.0, shininess=200,
                        refraction_strength=rng.uniform(0.75, 1.0) if solid else rng.uniform(0.5, 0.8))
    c1 = _hsv(rng.uniform(0, 1), rng.uniform(0.5, 0.95), rng.uniform(0.5, 0.95))
    c2 = _hsv(rng.uniform(0, 1), rng.uniform(0.3, 0.9), rng.uniform(0.2, 0.95))
    if family == "box":
        return Material("cardboard_print", c1, "blocks", c2, texture_scale=rng.uniform(0.02, 0.05), texture_seed=seed,
                        specular=0.15, shininess=15)
    if family == "can":
        return Material("tin_can", (0.6, 0.6, 0.62), "blocks", c2, texture_scale=0.025, texture_seed=seed,
                        band=(0.12 * height, 0.88 * height), specular=0.9, shininess=60)
    if family == "bottle":
        return Material("plastic_bottle", c1, "stripes", (0.9, 0.9, 0.9), texture_scale=0.03, texture_seed=seed,
                        band=(0.25 * height, 0.5 * height), specular=0.6, shininess=50)
    if family in ("mug", "bowl"):
        tex = "stripes" if rng.random() < 0.3 else "none"
        return Material("ceramic", c1, tex, (0.9, 0.9, 0.88), texture_scale=0.02, specular=0.5, shininess=60)
    if family == "sphere":  # fruit, balls
        fruit = _hsv(rng.choice([0.0, 0.08, 0.15, 0.3]), 0.85, rng.uniform(0.6, 0.9))
        return Material("fruit", fruit, "noise", tuple(0.7 * c for c in fruit), texture_scale=0.008, texture_seed=seed,
                        specular=0.35, shininess=25)
    if family == "convex":
        return Material("stone" if rng.random() < 0.5 else "toy", c1, "noise", c2, texture_scale=0.015,
                        texture_seed=seed, specular=0.1)
    kind = ["none", "stripes", "checker"][int(rng.integers(3))]
    return Material("plastic", c1, kind, c2, texture_scale=rng.uniform(0.01, 0.03), texture_seed=seed,
                    specular=0.4, shininess=40)


def model_library(cfg: DomainConfig, seed: int) -> list[tuple[str, trimesh.Trimesh, Material]]:
    """The fixed models of a library domain (BOP obj ids 1..N), deterministic in (config, seed)."""
    rng = np.random.default_rng([seed, 9001])
    out = []
    for i in range(cfg.model_library):
        family = cfg.families[i % len(cfg.families)]
        mesh = make_object(family, rng)
        out.append((family, mesh, object_material(family, rng, transparent=False, textureless=cfg.textureless,
                                                  height=float(mesh.extents[2]))))
    return out


def build_scene(cfg: DomainConfig, rng: np.random.Generator, *, library=None) -> Scene:
    """One random scene of a domain: supports, lights, and objects resting without interpenetration."""
    supports, support_z, kind = build_supports(cfg.support, rng, textureless=cfg.textureless)
    n = int(rng.integers(cfg.n_objects[0], cfg.n_objects[1] + 1))
    candidates, meta = [], []
    for i in range(n):
        if library:
            model_id = int(rng.integers(len(library)))
            family, mesh, mat = library[model_id]
            model_id += 1
        else:
            family = cfg.families[int(rng.integers(len(cfg.families)))]
            mesh = make_object(family, rng)
            if cfg.object_scale != (1.0, 1.0):
                mesh.apply_scale(float(rng.uniform(*cfg.object_scale)))
            capable = family in TRANSPARENT_CAPABLE
            glass = capable and (rng.random() < cfg.transparent_fraction or i < cfg.min_transparent)
            mat = object_material(family, rng, transparent=glass, textureless=cfg.textureless,
                                  height=float(mesh.extents[2]))
            model_id = None
        tumble = rng.random() < cfg.tumble_prob and family not in ("glass", "bowl", "mug")
        lie = can_lie_down(family) and rng.random() < cfg.lie_down_prob
        candidates.append((mesh, rest_rotation(mesh, rng, lie_down=lie, tumble=tumble)))
        meta.append((family, mat, model_id))
    half = (cfg.spread, cfg.spread * 0.8)
    if kind == "bin":
        inner = supports[-1].mesh.bounds
        half = (min(half[0], (inner[1, 0] - inner[0, 0]) / 2 - 0.015), min(half[1], (inner[1, 1] - inner[0, 1]) / 2 - 0.015))
    jitter = 0.0 if kind == "bin" else 0.05
    center = np.array([rng.uniform(-jitter, jitter), rng.uniform(-jitter, jitter) * 0.8, support_z])
    placed = place_objects(candidates, supports, rng, center=center, half_extent=half, support_z=support_z,
                           max_stack=0.3 if kind == "bin" else 0.25)
    objects = []
    for inst, (idx, pose) in enumerate(placed, start=1):
        family, mat, model_id = meta[idx]
        objects.append(SceneObject(inst, family, CLASS_IDS[family], candidates[idx][0], pose, mat, model_id))
    n_lights = 1 + int(rng.random() < 0.6)
    lights = []
    for j in range(n_lights):
        a = rng.uniform(0, 2 * np.pi)
        r = rng.uniform(0.3, 1.2)
        pos = (center[0] + r * np.cos(a), center[1] + r * np.sin(a), support_z + rng.uniform(1.0, 1.8))
        lights.append(Light(tuple(map(float, pos)), intensity=float(rng.uniform(0.6, 0.9) / (1 + 0.6 * j))))
    return Scene(objects, supports, lights, ambient=float(rng.uniform(0.18, 0.32)),
                 target=center + np.array([0, 0, 0.03]), support_kind=kind)


def camera_path(cfg: DomainConfig, scene: Scene, rng: np.random.Generator, n: int, *, width: int, height: int) -> list[Camera]:
    """`n` cameras viewing `scene`: one repeated (fixed), a smooth orbit, or independent views."""
    model = camera_model(cfg.camera)
    k = model.intrinsics(width, height)

    def at(az: float, el: float, dist: float, roll: float, jitter: np.ndarray) -> Camera:
        e = np.radians(el)
        eye = scene.target + dist * np.array([np.cos(e) * np.cos(az), np.cos(e) * np.sin(az), np.sin(e)])
        return Camera(k, look_at(eye, scene.target + jitter, roll=roll), model)

    def draw() -> tuple[float, float, float, float, np.ndarray]:
        return (rng.uniform(0, 2 * np.pi), rng.uniform(*cfg.elevation_deg), rng.uniform(*cfg.distance),
                np.radians(rng.uniform(-cfg.roll_deg, cfg.roll_deg)), rng.uniform(-0.04, 0.04, 3) * [1, 1, 0.5])

    if cfg.trajectory == "views":
        return [at(*draw()) for _ in range(n)]
    az, el, dist, roll, jit = draw()
    if cfg.trajectory == "fixed":
        cam = at(az, el, dist, roll, jit)
        return [cam] * n
    sweep = rng.uniform(np.radians(60), np.radians(150)) * rng.choice([-1, 1])
    lo, hi = cfg.elevation_deg
    phase = rng.uniform(0, 2 * np.pi)
    cams = []
    for j in range(n):
        s = j / max(cfg.frames_per_scene - 1, 1)
        elev = lo + (hi - lo) * (0.5 + 0.5 * np.sin(phase + 2 * np.pi * s))
        d = dist * (1 + 0.08 * np.sin(phase + 3 * np.pi * s))
        cams.append(at(az + sweep * s, elev, d, roll * np.cos(np.pi * s), jit * (1 - 0.5 * s)))
    return cams

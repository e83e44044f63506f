"""The scene description (meshes, poses, materials, lights) and collision-free placement on a support.

A `Scene` is pure data, independent of any camera or renderer: the synthetic domains build one with
`place_objects`, and a physics simulator can build one from its own object poses and hand it to
`backend.data.synthetic.render.render` (same sensor and transparency model). World frame: metres, z up,
the floor at z = 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import trimesh

from backend.data.synthetic.raycast import Raycaster
from backend.data.synthetic.shading import Light, Material

__all__ = ["SceneObject", "Support", "Scene", "SUPPORT_LABELS", "place_objects", "rest_rotation"]

SUPPORT_LABELS = {"floor": 1, "wall": 1, "table": 2, "bin": 2}  # OCID-style background ids (0 = no return)


@dataclass
class SceneObject:
    """One object instance: a mesh in its own frame placed in the world by `pose` (4x4 model-to-world)."""

    instance_id: int  # 1..N, the id its pixels get in the instance mask
    family: str  # procedural family (see objects.FAMILIES)
    class_id: int  # semantic id of the family (objects.CLASS_IDS)
    mesh: trimesh.Trimesh  # model frame, metres
    pose: np.ndarray  # 4x4 model-to-world, metres
    material: Material
    model_id: int | None = None  # index in a fixed model library (BOP obj_id), None for one-off meshes

    def world_mesh(self) -> trimesh.Trimesh:
        m = self.mesh.copy()
        m.apply_transform(self.pose)
        return m

    def describe(self) -> dict[str, Any]:
        return {
            "instance_id": self.instance_id, "family": self.family, "class_id": self.class_id,
            "model_id": self.model_id, "pose": np.round(self.pose, 6).tolist(), "material": self.material.name,
            "transparent": self.material.transparent,
        }


@dataclass
class Support:
    """Static geometry that is not an object: table, floor, bin, walls. Mesh in world coordinates."""

    name: str  # "table" | "floor" | "bin" | "wall"
    mesh: trimesh.Trimesh
    material: Material

    @property
    def label(self) -> int:
        return SUPPORT_LABELS.get(self.name, 1)


@dataclass
class Scene:
    """Everything a renderer needs except the camera."""

    objects: list[SceneObject]
    supports: list[Support]
    lights: list[Light]
    ambient: float = 0.25  # ambient light level (linear)
    background: tuple[float, float, float] = (0.02, 0.02, 0.025)  # radiance of rays that hit nothing
    target: np.ndarray = field(default_factory=lambda: np.zeros(3))  # workspace centre cameras look at (m)
    support_kind: str = "table"  # "table" | "floor" | "bin": what the objects rest on

    def subset(self, n_objects: int) -> "Scene":
        """The scene with only its first `n_objects` objects (placement order, so the rest still rest)."""
        return replace(self, objects=list(self.objects[:n_objects]))

    @property
    def has_transparent(self) -> bool:
        return any(o.material.transparent for o in self.objects)

    def describe(self) -> dict[str, Any]:
        """JSON-able summary (no meshes): objects with pose/family/material, supports, lights."""
        return {
            "support": self.support_kind,
            "objects": [o.describe() for o in self.objects],
            "supports": [s.name for s in self.supports],
            "lights": [{"position": list(map(float, l.position)), "intensity": l.intensity} for l in self.lights],
            "target": [float(x) for x in self.target],
        }


def _rot(axis: str, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def rest_rotation(mesh: trimesh.Trimesh, rng: np.random.Generator, *, lie_down: bool, tumble: bool) -> np.ndarray:
    """3x3 rotation of a resting orientation: upright, on its side (`lie_down`), or, for `tumble`, on a
    random face of the convex hull picked with probability proportional to its area (a stable-looking rest);
    always followed by a random yaw about world z."""
    r = np.eye(3)
    if tumble:
        hull = mesh.convex_hull
        f = rng.choice(len(hull.faces), p=hull.area_faces / hull.area_faces.sum())
        n = hull.face_normals[f]
        r = trimesh.geometry.align_vectors(n, [0.0, 0.0, -1.0])[:3, :3]
    elif lie_down:
        r = _rot("x", np.pi / 2)
    return _rot("z", rng.uniform(0, 2 * np.pi)) @ r


class _HeightMap:
    """Top surface height (m) of everything placed so far on a regular x/y grid over the workspace.

    The supports' heights are raycast on demand (`window`), one vertical ray per cell: placement reads only the
    middle of the grid, and a cell's height does not depend on which other cells were cast with it."""

    def __init__(self, supports: list[Support], center: np.ndarray, half: np.ndarray, res: float) -> None:
        self.res = res
        self.origin = np.asarray(center[:2], np.float64) - half
        nx, ny = (np.ceil(2 * half / res).astype(int) + 1)
        self._x, self._y = self.origin[0] + res * np.arange(nx), self.origin[1] + res * np.arange(ny)
        self._supports = Raycaster([s.mesh for s in supports])
        self.h = np.full((nx, ny), np.nan)  # NaN: not cast yet

    def window(self, ax: int, bx: int, ay: int, by: int) -> np.ndarray:
        """The view h[ax:bx, ay:by], its support heights cast first where still missing."""
        win = self.h[ax:bx, ay:by]
        todo = np.isnan(win)
        if todo.any():
            gx, gy = np.meshgrid(self._x[ax:bx], self._y[ay:by], indexing="ij")
            t = self._supports.cast_rays(_vertical_rays(np.c_[gx[todo], gy[todo]], _HIGH, -1.0)).t
            win[todo] = np.where(np.isfinite(t), _HIGH - t, -np.inf)
        return win


_HIGH, _LOW = 20.0, -20.0


def _vertical_rays(xy: np.ndarray, z: float, dz: float) -> np.ndarray:
    """Packed rays float32[N, 6] from (x, y, z) along (0, 0, dz)."""
    rays = np.zeros((len(xy), 6), np.float32)
    rays[:, :2] = xy
    rays[:, 2] = z
    rays[:, 5] = dz
    return rays


def _profiles(verts: np.ndarray, faces: np.ndarray, res: float) -> tuple[np.ndarray, np.ndarray]:
    """Bottom and top height (m) of a mesh (x/y centred, base at z = 0) on a grid of cell offsets
    k * res; -inf / +inf bottom where no material is above the cell. Returns (bottom, top), float[nx, ny]."""
    lo, hi = verts[:, :2].min(0), verts[:, :2].max(0)
    kx = np.arange(np.floor(lo[0] / res), np.ceil(hi[0] / res) + 1)
    ky = np.arange(np.floor(lo[1] / res), np.ceil(hi[1] / res) + 1)
    gx, gy = np.meshgrid(kx * res, ky * res, indexing="ij")
    xy = np.c_[gx.ravel(), gy.ravel()]
    rays = np.concatenate([_vertical_rays(xy, _LOW, 1.0), _vertical_rays(xy, _HIGH, -1.0)])
    t = Raycaster([(verts, faces)]).cast_rays(rays).t
    up, down = t[:len(xy)], t[len(xy):]  # first hits from below and from above
    bottom = np.where(np.isfinite(up), _LOW + up, np.inf).reshape(gx.shape)
    top = np.where(np.isfinite(down), _HIGH - down, -np.inf).reshape(gx.shape)
    return bottom, top, int(kx[0]), int(ky[0])


def place_objects(
    meshes: list[tuple[trimesh.Trimesh, np.ndarray]],
    supports: list[Support],
    rng: np.random.Generator,
    *,
    center: np.ndarray,
    half_extent: tuple[float, float],
    support_z: float,
    max_stack: float = 0.25,
    tries: int = 12,
    gap: float = 0.001,
    res: float = 0.002,
) -> list[tuple[int, np.ndarray]]:
    """Drop meshes one after another onto the supports and earlier objects, never interpenetrating.

    A height map of the top surface of everything placed (grid `res` metres) is kept; a mesh dropped at
    (x, y) comes to rest at the lowest z where its bottom profile clears that surface everywhere, and then
    raises the map by its own top profile. Overhangs are treated as solid below (conservative).

    Args:
        meshes: (mesh in its own frame, 3x3 resting rotation) per candidate object, in placement order.
        supports: static geometry objects may rest on (world coordinates).
        rng: picks x/y positions.
        center: float[3] centre of the placement area (m); half_extent: its half-size in x and y (m).
        support_z: height of the support's top surface (m); objects resting higher than
            `support_z + max_stack` are rejected (they landed on a wall or a rim).
        tries: x/y positions tried per object before it is left out.
        gap: clearance added above the contact point (m).
        res: height-map resolution (m).

    Returns:
        (index into `meshes`, 4x4 model-to-world pose) for each object that found a place, in order.
    """
    half = np.asarray(half_extent, np.float64)
    margin = 0.15
    hmap = _HeightMap(supports, np.asarray(center), half + margin, res)
    nx, ny = hmap.h.shape
    # Cast the supports' heights under every window the objects can be tried at in one go (the rest on demand).
    reach = max([half.max()] + [float(np.ptp(m.vertices @ r.T, axis=0)[:2].max()) / 2 for m, r in meshes])
    lo_c = np.floor((np.asarray(center[:2]) - reach - hmap.origin) / res).astype(int) - 2
    hi_c = np.ceil((np.asarray(center[:2]) + reach - hmap.origin) / res).astype(int) + 3
    hmap.window(max(lo_c[0], 0), min(hi_c[0], nx), max(lo_c[1], 0), min(hi_c[1], ny))
    out: list[tuple[int, np.ndarray]] = []
    for i, (mesh, rot) in enumerate(meshes):
        v = mesh.vertices @ rot.T
        lo, hi = v.min(0), v.max(0)
        base = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
        v0 = v + base
        bottom, top, k0x, k0y = _profiles(v0, mesh.faces, res)
        solid = np.isfinite(bottom)
        room = np.maximum(half - (hi[:2] - lo[:2]) / 2, 0.0)
        for _ in range(tries):
            xy = np.asarray(center[:2]) + rng.uniform(-room, room)
            cx, cy = np.round((xy - hmap.origin) / res).astype(int)
            ax, ay = cx + k0x, cy + k0y
            bx, by = ax + bottom.shape[0], ay + bottom.shape[1]
            if ax < 0 or ay < 0 or bx > nx or by > ny:
                continue
            window = hmap.window(ax, bx, ay, by)
            under = window[solid]
            if not np.isfinite(under).any():
                continue
            z = float(np.max(under - bottom[solid]))
            if z > support_z + max_stack or z < support_z - 0.01:
                continue
            hmap.h[ax:bx, ay:by] = np.maximum(window, np.where(np.isfinite(top), top + z + gap, -np.inf))
            pose = np.eye(4)
            pose[:3, :3] = rot
            pose[:3, 3] = base + np.array([hmap.origin[0] + cx * res, hmap.origin[1] + cy * res, z + gap])
            out.append((i, pose))
            break
    return out

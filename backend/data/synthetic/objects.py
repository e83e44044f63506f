"""Procedural object families: watertight triangle meshes of tabletop items and industrial parts.

Every builder returns a `trimesh.Trimesh` in the object's own frame, in metres: z up, the resting base at
z = 0 and the bounding box centred on the z axis. Class ids (`CLASS_IDS`) are 1-based indices into `FAMILIES`
and are what the synthetic domains write as semantic labels (0 = background / support).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import shapely.geometry as sg
import trimesh
from shapely import affinity

__all__ = ["FAMILIES", "CLASS_IDS", "HOUSEHOLD", "INDUSTRIAL", "TRANSPARENT_CAPABLE", "make_object", "can_lie_down"]

FAMILIES: tuple[str, ...] = (
    "box", "cylinder", "can", "bottle", "glass", "mug", "bowl", "sphere", "torus", "convex",
    "bracket", "flange", "nut", "gear",
)
CLASS_IDS: dict[str, int] = {name: i + 1 for i, name in enumerate(FAMILIES)}
HOUSEHOLD: tuple[str, ...] = ("box", "cylinder", "can", "bottle", "glass", "mug", "bowl", "sphere", "torus", "convex")
INDUSTRIAL: tuple[str, ...] = ("bracket", "flange", "nut", "gear", "box", "cylinder", "torus", "convex")
TRANSPARENT_CAPABLE: tuple[str, ...] = ("bottle", "glass", "bowl", "cylinder", "box", "sphere", "convex")

_SECTIONS = 40  # facets around revolved shapes: smooth under interpolated normals, cheap to raycast


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _revolve(profile: list[tuple[float, float]]) -> trimesh.Trimesh:
    """Revolve a closed (radius, z) profile that starts and ends on the axis into a watertight solid."""
    return trimesh.creation.revolve(np.asarray(profile, dtype=np.float64), sections=_SECTIONS)


def _box(rng: np.random.Generator) -> trimesh.Trimesh:
    kind = rng.integers(3)
    if kind == 0:  # packaging box (cereal, tea)
        ext = [_u(rng, 0.05, 0.16), _u(rng, 0.03, 0.08), _u(rng, 0.08, 0.22)]
    elif kind == 1:  # flat box (book, board game)
        ext = [_u(rng, 0.10, 0.20), _u(rng, 0.08, 0.15), _u(rng, 0.02, 0.05)]
    else:  # cube-ish block
        s = _u(rng, 0.04, 0.09)
        ext = [s * _u(rng, 0.8, 1.2), s * _u(rng, 0.8, 1.2), s * _u(rng, 0.8, 1.2)]
    return trimesh.creation.box(extents=ext)


def _cylinder(rng: np.random.Generator) -> trimesh.Trimesh:
    r, h = _u(rng, 0.02, 0.05), _u(rng, 0.04, 0.18)
    return trimesh.creation.cylinder(radius=r, height=h, sections=_SECTIONS)


def _can(rng: np.random.Generator) -> trimesh.Trimesh:
    r, h = _u(rng, 0.028, 0.045), _u(rng, 0.07, 0.14)
    rim, bead = 0.004, 0.9 * r
    return _revolve([(0, 0), (bead, 0), (r, rim), (r, h - rim), (bead, h), (0, h)])


def _bottle(rng: np.random.Generator) -> trimesh.Trimesh:
    r, h = _u(rng, 0.028, 0.045), _u(rng, 0.16, 0.28)
    neck_r = _u(rng, 0.010, 0.016)
    body = h * _u(rng, 0.50, 0.65)
    shoulder = h * _u(rng, 0.75, 0.85)
    return _revolve([
        (0, 0), (r * 0.92, 0), (r, 0.006), (r, body), (0.5 * (r + neck_r) * 1.05, 0.5 * (body + shoulder)),
        (neck_r, shoulder), (neck_r, h - 0.012), (neck_r * 1.15, h - 0.010), (neck_r * 1.15, h), (0, h),
    ])


def _glass(rng: np.random.Generator) -> trimesh.Trimesh:
    r_bot, r_top, h = _u(rng, 0.022, 0.035), _u(rng, 0.030, 0.045), _u(rng, 0.07, 0.14)
    t, base = 0.0025, _u(rng, 0.006, 0.014)
    if rng.random() < 0.25:  # stemmed glass
        stem_h, foot = h * 0.45, r_top * 0.9
        return _revolve([
            (0, 0), (foot, 0), (foot, 0.003), (0.005, 0.006), (0.005, stem_h), (r_top * 0.8, stem_h + 0.02),
            (r_top, h), (r_top - t, h), (r_top * 0.8 - t, stem_h + 0.022), (0, stem_h + 0.006),
        ])
    return _revolve([(0, 0), (r_bot, 0), (r_top, h), (r_top - t, h), (r_bot - t, base), (0, base)])


def _mug(rng: np.random.Generator) -> trimesh.Trimesh:
    r, h, t = _u(rng, 0.035, 0.045), _u(rng, 0.08, 0.11), 0.004
    body = _revolve([(0, 0), (r, 0), (r, h), (r - t, h), (r - t, 0.008), (0, 0.008)])
    major, minor = h * 0.28, 0.0055
    handle = trimesh.creation.torus(major_radius=major, minor_radius=minor, major_sections=24, minor_sections=10)
    handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    handle.apply_translation([r + major * 0.45, 0, h * 0.52])
    mesh = trimesh.util.concatenate([body, handle])
    mesh.apply_translation([-0.5 * (mesh.bounds[0, 0] + mesh.bounds[1, 0]), 0, 0])
    return mesh


def _bowl(rng: np.random.Generator) -> trimesh.Trimesh:
    r, h, t = _u(rng, 0.06, 0.09), _u(rng, 0.035, 0.06), 0.004
    a = np.linspace(0, np.pi / 2, 9)
    outer = [(r * 0.45 + (r - r * 0.45) * np.sin(x), h * (1 - np.cos(x))) for x in a]
    inner = [(max(rr - t, 0.0), max(z, 0.0) + t) for rr, z in outer[::-1]]
    return _revolve([(0, 0), *outer, *inner[:-1], (0, t)])


def _sphere(rng: np.random.Generator) -> trimesh.Trimesh:
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=_u(rng, 0.025, 0.05))
    mesh.apply_translation([0, 0, -mesh.bounds[0, 2]])
    return mesh


def _torus(rng: np.random.Generator) -> trimesh.Trimesh:
    major = _u(rng, 0.025, 0.05)
    minor = major * _u(rng, 0.2, 0.4)
    return trimesh.creation.torus(major_radius=major, minor_radius=minor, major_sections=32, minor_sections=14)


def _convex(rng: np.random.Generator) -> trimesh.Trimesh:
    axes = np.array([_u(rng, 0.02, 0.06), _u(rng, 0.02, 0.05), _u(rng, 0.015, 0.04)])
    pts = rng.normal(size=(int(rng.integers(10, 24)), 3))
    pts = pts / np.linalg.norm(pts, axis=1, keepdims=True) * axes * rng.uniform(0.7, 1.0, size=(len(pts), 1))
    return trimesh.convex.convex_hull(pts)


def _extrude(poly: sg.Polygon, height: float) -> trimesh.Trimesh:
    return trimesh.creation.extrude_polygon(poly, height)


def _bracket(rng: np.random.Generator) -> trimesh.Trimesh:
    a, b, t, w = _u(rng, 0.05, 0.09), _u(rng, 0.04, 0.07), _u(rng, 0.006, 0.012), _u(rng, 0.025, 0.05)
    poly = sg.Polygon([(0, 0), (a, 0), (a, t), (t, t), (t, b), (0, b)])
    if rng.random() < 0.5:  # gusset
        poly = poly.union(sg.Polygon([(t, t), (t + 0.4 * a, t), (t, t + 0.4 * b)]))
    mesh = _extrude(poly, w)  # L profile in x-y, extruded along z; rotate so the long leg rests on the table
    mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    return mesh


def _flange(rng: np.random.Generator) -> trimesh.Trimesh:
    r, hub_r, hole = _u(rng, 0.035, 0.06), _u(rng, 0.015, 0.025), _u(rng, 0.006, 0.012)
    t, hub_h = _u(rng, 0.006, 0.012), _u(rng, 0.02, 0.04)
    profile = [(hole, 0), (r, 0), (r, t), (hub_r, t), (hub_r, hub_h), (hole, hub_h), (hole, 0)]
    return trimesh.creation.revolve(np.asarray(profile, dtype=np.float64), sections=_SECTIONS)


def _nut(rng: np.random.Generator) -> trimesh.Trimesh:
    s, h = _u(rng, 0.015, 0.035), _u(rng, 0.01, 0.025)
    hexagon = sg.Polygon([(s * np.cos(a), s * np.sin(a)) for a in np.arange(6) * np.pi / 3])
    return _extrude(hexagon.difference(sg.Point(0, 0).buffer(s * _u(rng, 0.4, 0.6), 24)), h)


def _gear(rng: np.random.Generator) -> trimesh.Trimesh:
    r, teeth, h = _u(rng, 0.025, 0.05), int(rng.integers(10, 20)), _u(rng, 0.008, 0.02)
    depth = r * 0.15
    angles = np.linspace(0, 2 * np.pi, teeth * 4, endpoint=False)
    radii = np.tile([r - depth, r, r, r - depth], teeth)
    gear = sg.Polygon(np.c_[radii * np.cos(angles + np.pi / (4 * teeth)), radii * np.sin(angles + np.pi / (4 * teeth))])
    gear = gear.difference(sg.Point(0, 0).buffer(r * 0.25, 24))
    if rng.random() < 0.6:
        for k in range(4):
            a = k * np.pi / 2
            gear = gear.difference(affinity.translate(sg.Point(0, 0).buffer(r * 0.14, 16),
                                                      r * 0.55 * np.cos(a), r * 0.55 * np.sin(a)))
    return _extrude(gear, h)


_BUILDERS: dict[str, Callable[[np.random.Generator], trimesh.Trimesh]] = {
    "box": _box, "cylinder": _cylinder, "can": _can, "bottle": _bottle, "glass": _glass, "mug": _mug,
    "bowl": _bowl, "sphere": _sphere, "torus": _torus, "convex": _convex, "bracket": _bracket,
    "flange": _flange, "nut": _nut, "gear": _gear,
}


def make_object(family: str, rng: np.random.Generator) -> trimesh.Trimesh:
    """Build one random member of a family.

    Args:
        family: one of `FAMILIES`.
        rng: the random generator that picks dimensions (same state -> same mesh).

    Returns:
        A watertight-component `trimesh.Trimesh` in metres: z up, base at z = 0, bounding box centred in x/y.
    """
    if family not in _BUILDERS:
        raise ValueError(f"unknown object family {family!r}; known families: {', '.join(FAMILIES)}")
    mesh = _BUILDERS[family](rng)
    lo, hi = mesh.bounds
    mesh.apply_translation([-0.5 * (lo[0] + hi[0]), -0.5 * (lo[1] + hi[1]), -lo[2]])
    mesh.merge_vertices()
    return mesh


def can_lie_down(family: str) -> bool:
    """Whether a family also rests on its side (cans, bottles, cylinders) in cluttered piles."""
    return family in ("can", "bottle", "cylinder", "glass")

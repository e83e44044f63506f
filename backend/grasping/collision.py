"""Collision geometry from the synthetic generator's trimesh meshes: convex hulls, split where concave.

Pure geometry (trimesh only). A convex enough mesh becomes its convex hull; a concave one (mugs, bowls,
glasses, brackets, gears, ...) is cut recursively in half across its longest extent, the cut capped, until each
piece is nearly convex, and becomes the hulls of the pieces. This stands in for VHACD, which takes seconds to
minutes per mesh on this machine; results are cached per mesh content, so every model of a trial reuses them.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict

import numpy as np
import trimesh

__all__ = ["convex_pieces", "mass_properties", "DENSITY"]

# kg / m^3 by synthetic material name; boxes are hollow cardboard, glass is the shell's own glass.
DENSITY: dict[str, float] = {
    "cardboard_print": 250.0, "tin_can": 900.0, "plastic_bottle": 400.0, "ceramic": 2000.0, "fruit": 800.0,
    "stone": 1500.0, "toy": 300.0, "glass": 2500.0, "clear_plastic": 1200.0, "matte_part": 2700.0, "plastic": 700.0,
}
_CACHE: OrderedDict[str, list[np.ndarray]] = OrderedDict()
_CACHE_SIZE = 256


def _convexity(m: trimesh.Trimesh) -> float:
    try:
        return float(abs(m.volume) / max(m.convex_hull.volume, 1e-12))
    except Exception:  # degenerate (flat) pieces: their hull is as good as it gets
        return 1.0


def _split(m: trimesh.Trimesh, depth: int, *, max_depth: int, threshold: float, min_extent: float) -> list[np.ndarray]:
    if _convexity(m) >= threshold or depth >= max_depth or float(m.extents.max()) < min_extent:
        return [np.asarray(m.convex_hull.vertices, np.float64)]
    axis = int(np.argmax(m.extents))
    normal = np.zeros(3)
    normal[axis] = 1.0
    origin = m.bounds.mean(axis=0)
    out: list[np.ndarray] = []
    for sign in (1.0, -1.0):
        try:
            piece = trimesh.intersections.slice_mesh_plane(m, sign * normal, origin, cap=True)
        except Exception:  # cap triangulation can fail on slivers: keep the uncut half's hull instead
            piece = None
        if piece is None or len(piece.faces) < 4:
            continue
        out += _split(piece, depth + 1, max_depth=max_depth, threshold=threshold, min_extent=min_extent)
    return out or [np.asarray(m.convex_hull.vertices, np.float64)]


def convex_pieces(mesh: trimesh.Trimesh, *, threshold: float = 0.85, max_depth: int = 5,
                  min_extent: float = 0.006) -> list[np.ndarray]:
    """Approximate convex decomposition of a mesh.

    Args:
        mesh: the object in its own frame, metres (watertight components; a mug is body + handle).
        threshold: a piece whose volume is at least this fraction of its hull's volume is kept as its hull.
        max_depth: at most 2**max_depth pieces per connected component.
        min_extent: pieces smaller than this (m) are not cut further.

    Returns:
        One float64[V, 3] array of hull vertices (same frame as `mesh`) per convex piece, at least one.
    """
    key = hashlib.blake2b(np.ascontiguousarray(mesh.vertices, np.float64).tobytes()
                          + np.ascontiguousarray(mesh.faces, np.int64).tobytes()
                          + repr((threshold, max_depth, min_extent)).encode(), digest_size=16).hexdigest()
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    pieces: list[np.ndarray] = []
    for part in mesh.split(only_watertight=False) or [mesh]:
        pieces += _split(part, 0, max_depth=max_depth, threshold=threshold, min_extent=min_extent)
    _CACHE[key] = pieces
    if len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return pieces


def mass_properties(mesh: trimesh.Trimesh, material: str, *, min_mass: float = 0.03,
                    max_mass: float = 1.0) -> tuple[float, np.ndarray]:
    """(mass in kg, centre of mass float64[3] in the mesh frame) from volume x material density, clamped."""
    density = DENSITY.get(material, 600.0)
    volume = abs(float(mesh.volume)) if mesh.is_volume else float(mesh.convex_hull.volume)
    mass = float(np.clip(volume * density, min_mass, max_mass))
    com = np.asarray(mesh.center_mass if mesh.is_volume else mesh.bounds.mean(axis=0), np.float64)
    return mass, com

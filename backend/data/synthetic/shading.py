"""The shading model of the synthetic renderer (pure numpy maths); materials: `material`, textures: `textures`.

Colours are linear RGB in [0, 1] until `to_srgb8` turns them into 8-bit sRGB. Shading: albedo x
(hemispherical ambient + Lambert) + Blinn-Phong specular, per point light, each light multiplied by a shadow
factor in [0, 1] that the renderer gets from shadow rays.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from backend.data.synthetic.material import TEXTURES, Material
from backend.data.synthetic.textures import albedo_at, albedo_columns, value_noise
from backend.data.synthetic.vec3 import Cols, dot

__all__ = [
    "TEXTURES", "Material", "Light", "albedo_at", "albedo_columns", "value_noise", "shade", "shade_columns",
    "fresnel_schlick", "refract", "environment", "to_srgb8",
]


@dataclass(frozen=True)
class Light:
    """A point light in world coordinates (metres), with linear RGB intensity."""

    position: tuple[float, float, float] = (0.0, 0.0, 2.0)
    color: tuple[float, float, float] = field(default=(1.0, 1.0, 1.0))
    intensity: float = 0.8

    def __post_init__(self) -> None:
        if len(self.position) != 3 or not np.all(np.isfinite(self.position)):
            raise ValueError(f"Light.position must be 3 finite metres, got {self.position!r}")
        if not self.intensity >= 0:
            raise ValueError(f"Light.intensity must be >= 0, got {self.intensity!r}")


# -- lighting ---------------------------------------------------------------------------------------------


def shade(
    points: np.ndarray,
    normals: np.ndarray,
    view_dirs: np.ndarray,
    albedo: np.ndarray,
    specular: np.ndarray,
    shininess: np.ndarray,
    lights: list[Light],
    shadows: np.ndarray,
    *,
    ambient: float = 0.25,
) -> np.ndarray:
    """Lambert + Blinn-Phong shading of surface points.

    Args:
        points: float[N, 3] world points, metres.
        normals: float[N, 3] unit world normals facing the viewer.
        view_dirs: float[N, 3] unit directions from the point towards the viewer.
        albedo: float[N, 3] linear RGB. specular, shininess: float[N] per point (or one number for all).
        lights: the scene's point lights.
        shadows: float[N, L] visibility of each light in [0, 1] (1 = lit).
        ambient: hemispherical ambient level (sky from +z, half as much from below).

    Returns:
        float32[N, 3] linear RGB (may exceed 1 on highlights; tone-mapped by `to_srgb8`).
    """
    def cols(a):
        a = np.asarray(a)
        return tuple(np.ascontiguousarray(a[:, k]) for k in range(3))

    return shade_columns(cols(points), cols(normals), cols(view_dirs), cols(albedo), specular, shininess, lights,
                         np.asarray(shadows), ambient=ambient)


def shade_columns(points: Cols, normals: Cols, view_dirs: Cols, albedo: Cols, specular: np.ndarray | float,
                  shininess: np.ndarray | float, lights: list[Light], shadows: np.ndarray, *,
                  ambient: float = 0.25) -> np.ndarray:
    """`shade` with the four vector arguments given as (x, y, z) columns (float[N] each); float32[N, 3] out."""
    # Blocks of rows, one coordinate at a time on contiguous columns: every temporary stays in the cache. The
    # arithmetic (and its rounding order) is that of the textbook (N, 3) expressions in the comments.
    n = len(points[0])
    out = np.empty((n, 3), np.float32)
    amb0, amb1 = np.float32(0.75 * ambient), np.float32(0.25 * ambient)
    lit = [(np.asarray(l.position, np.float32), np.float32(l.intensity),
            np.broadcast_to(np.asarray(l.color, np.float32), (3,))) for l in lights]  # a scalar colour is grey
    for s in range(0, n, _SHADE_BLOCK):
        e = min(s + _SHADE_BLOCK, n)
        p, nrm, view, alb = ([c[s:e] for c in v] for v in (points, normals, view_dirs, albedo))
        sky = amb1 * nrm[2]  # hemispherical ambient
        sky += amb0
        col = [a * sky for a in alb]
        for li, (pos, intensity, color) in enumerate(lit):
            to_l = [pos[k] - p[k] for k in range(3)]
            dist2 = dot(to_l, to_l)
            inv = 1.0 / np.sqrt(np.maximum(dist2, 1e-12))
            l_dir = [c * inv for c in to_l]
            scale = shadows[s:e, li] * intensity  # shadow * intensity / (1 + 0.15 dist2)
            att = 0.15 * dist2
            att += 1.0
            scale /= att
            ndl = np.clip(dot(nrm, l_dir), 0.0, None)
            half = [l_dir[k] + view[k] for k in range(3)]
            ndh = dot(nrm, half)
            ndh /= np.sqrt(np.maximum(dot(half, half), 1e-12))
            np.clip(ndh, 0.0, 1.0, out=ndh)
            spec = _rows(specular, s, e) * np.power(ndh, _rows(shininess, s, e))
            spec *= ndl > 0
            for c in range(3):  # col += scale * color * (albedo * ndl + spec)
                term = alb[c] * ndl
                term += spec
                term *= scale * color[c]
                col[c] += term
        for c in range(3):
            out[s:e, c] = col[c]
    return out


_SHADE_BLOCK = 32768  # rows per block of `shade` (its ~20 float32 temporaries fit in the L2 cache)


def _rows(v, s: int, e: int):
    """v[s:e] of a per-point array; a scalar as it is (a Python float stays a weakly typed scalar)."""
    return v[s:e] if np.ndim(v) else v


def fresnel_schlick(cos_theta: np.ndarray, ior: float | np.ndarray) -> np.ndarray:
    """Schlick's reflectance of a dielectric for the cosine between view ray and normal, float[N] in [0, 1]."""
    f0 = ((np.asarray(ior) - 1.0) / (np.asarray(ior) + 1.0)) ** 2
    return f0 + (1.0 - f0) * (1.0 - np.clip(cos_theta, 0.0, 1.0)) ** 5


def refract(d: np.ndarray, n: np.ndarray, eta: float | np.ndarray) -> np.ndarray:
    """Snell refraction of unit directions `d` (float[N, 3]) at unit normals `n` facing against `d`.

    `eta` = n_outside / n_inside. Total internal reflection falls back to the straight direction.
    """
    eta = np.asarray(eta, np.float32).reshape(-1, 1) if np.ndim(eta) else np.float32(eta)
    cos_i = -np.einsum("ij,ij->i", d, n)[:, None]
    k = 1.0 - eta**2 * (1.0 - cos_i**2)
    t = eta * d + (eta * cos_i - np.sqrt(np.clip(k, 0.0, None))) * n
    t = np.where(k < 0, d, t).astype(np.float32, copy=False)
    return t / np.maximum(np.sqrt(np.einsum("ij,ij->i", t, t)), np.float32(1e-12))[:, None]


def environment(dirs: np.ndarray) -> np.ndarray:
    """Radiance of the surrounding room seen along unit world directions (float[N, 3]), linear RGB float32[N, 3].

    A bright ceiling with two window-like panels fading to a darker floor: what glass reflects.
    """
    z = dirs[:, 2:3]
    base = np.float32(0.18) + np.float32(0.55) * np.clip(0.5 + 0.5 * z, 0, 1) ** 2
    col = base * np.array([0.95, 0.97, 1.0], np.float32)
    az = np.arctan2(dirs[:, 1], dirs[:, 0])
    window = ((z[:, 0] > 0.25) & (z[:, 0] < 0.75) & (np.cos(2 * az) > 0.8)).astype(np.float32)[:, None]
    return (col + 0.9 * window).astype(np.float32)


_SRGB_LUT_N = 8192  # entries over sqrt(linear) in [0, _SRGB_SQRT_MAX]: about 1/8 of an 8-bit step apart
_SRGB_SQRT_MAX = 1.3  # sqrt(1.69): the tone curve reaches 255 below linear 1.6


def _tone(x: np.ndarray) -> np.ndarray:
    x = np.clip(np.asarray(x, np.float64), 0.0, None)
    x = np.where(x > 0.8, 0.8 + 0.2 * (1 - np.exp(-(x - 0.8) / 0.2)), x)
    return (np.clip(x, 0.0, 1.0) ** (1 / 2.2) * 255.0 + 0.5).astype(np.uint8)


@lru_cache(maxsize=1)
def _srgb_lut() -> np.ndarray:
    s = (np.arange(_SRGB_LUT_N + 1) + 0.5) * (_SRGB_SQRT_MAX / _SRGB_LUT_N)  # cell centres in sqrt space
    lut = _tone(s**2)
    lut[0] = 0
    lut.setflags(write=False)
    return lut


def to_srgb8(linear: np.ndarray) -> np.ndarray:
    """Tone-map linear RGB (any float array [..., 3]) to uint8 sRGB with a soft shoulder for highlights.

    A lookup table over sqrt(linear) (the curve is close to a square root, so its steps are even there)."""
    idx = np.maximum(np.asarray(linear, np.float32), np.float32(0.0))
    np.sqrt(idx, out=idx)
    idx *= np.float32(_SRGB_LUT_N / _SRGB_SQRT_MAX)
    np.minimum(idx, np.float32(_SRGB_LUT_N), out=idx)
    return np.take(_srgb_lut(), idx.astype(np.int32))

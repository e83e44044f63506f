"""Materials, procedural solid textures and the shading model of the synthetic renderer (pure numpy maths).

Colours are linear RGB in [0, 1] until `to_srgb8` turns them into 8-bit sRGB. Textures are solid (3D)
functions of the surface point in the object's own frame (metres), so no UV mapping is needed.
Shading: albedo x (hemispherical ambient + Lambert) + Blinn-Phong specular, per point light, each light
multiplied by a shadow factor in [0, 1] that the renderer gets from shadow rays.
"""

from __future__ import annotations

import json
from functools import lru_cache
from dataclasses import asdict, dataclass, field
from typing import Any

import cv2
import numpy as np

__all__ = [
    "TEXTURES", "Material", "Light", "albedo_at", "value_noise", "shade", "fresnel_schlick", "refract",
    "environment", "to_srgb8",
]

TEXTURES: tuple[str, ...] = ("none", "noise", "stripes", "checker", "blocks", "wood", "tiles")
_DEPTH_MODES = (None, "missing", "background", "mixed")


def _rgb(name: str, v: Any) -> tuple[float, float, float]:
    t = tuple(float(x) for x in v)
    if len(t) != 3 or not all(0.0 <= x <= 1.0 for x in t):
        raise ValueError(f"Material.{name} must be three linear RGB values in [0, 1], got {v!r}")
    return t  # type: ignore[return-value]


@dataclass(frozen=True)
class Material:
    """Surface appearance of one object or support.

    Attributes are linear RGB in [0, 1] and metres; see the field comments.
    """

    name: str = "plastic"  # human-readable kind, written to the frame's metadata
    albedo: tuple[float, float, float] = (0.6, 0.6, 0.6)  # base diffuse colour
    texture: str = "none"  # one of TEXTURES: procedural pattern mixing albedo and color2
    color2: tuple[float, float, float] = (0.1, 0.1, 0.1)  # second colour of the pattern
    texture_scale: float = 0.02  # pattern period in metres
    texture_seed: int = 0  # decorrelates the noise of different objects
    band: tuple[float, float] | None = None  # local z range (m) the pattern covers (can labels); None = all
    specular: float = 0.2  # Blinn-Phong specular weight
    shininess: float = 30.0  # Blinn-Phong exponent
    transparent: bool = False  # glass / clear plastic: refracted background, corrupted sensor depth
    ior: float = 1.5  # index of refraction (Fresnel and the refraction offset)
    tint: tuple[float, float, float] = (0.92, 0.96, 0.98)  # transmission colour of a transparent material
    refraction_strength: float = 0.7  # 0 = straight through, 1 = full entry refraction (solid glass)
    depth_mode: str | None = None  # transparent depth: missing | background | mixed; None = sensor draws one

    def __post_init__(self) -> None:
        object.__setattr__(self, "albedo", _rgb("albedo", self.albedo))
        object.__setattr__(self, "color2", _rgb("color2", self.color2))
        object.__setattr__(self, "tint", _rgb("tint", self.tint))
        if self.texture not in TEXTURES:
            raise ValueError(f"Material.texture must be one of {TEXTURES}, got {self.texture!r}")
        if not self.texture_scale > 0:
            raise ValueError(f"Material.texture_scale must be > 0 metres, got {self.texture_scale!r}")
        if self.band is not None:
            band = tuple(float(x) for x in self.band)
            if len(band) != 2 or band[0] >= band[1]:
                raise ValueError(f"Material.band must be (z_low, z_high) with z_low < z_high, got {self.band!r}")
            object.__setattr__(self, "band", band)
        if not 0.0 <= self.specular <= 2.0:
            raise ValueError(f"Material.specular must be in [0, 2], got {self.specular!r}")
        if not self.shininess >= 1.0:
            raise ValueError(f"Material.shininess must be >= 1, got {self.shininess!r}")
        if not 1.0 <= self.ior <= 3.0:
            raise ValueError(f"Material.ior must be in [1, 3], got {self.ior!r}")
        if not 0.0 <= self.refraction_strength <= 1.0:
            raise ValueError(f"Material.refraction_strength must be in [0, 1], got {self.refraction_strength!r}")
        if self.depth_mode not in _DEPTH_MODES:
            raise ValueError(f"Material.depth_mode must be one of {_DEPTH_MODES}, got {self.depth_mode!r}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Material":
        d = dict(d)
        if d.get("band") is not None:
            d["band"] = tuple(d["band"])
        return cls(**d)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_json(cls, s: str) -> "Material":
        return cls.from_dict(json.loads(s))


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


# -- procedural textures ----------------------------------------------------------------------------------


def _hash3(ix: np.ndarray, iy: np.ndarray, iz: np.ndarray, seed: int) -> np.ndarray:
    """Integer lattice hash -> float in [0, 1). Wrapping int64 arithmetic is intended."""
    with np.errstate(over="ignore"):
        n = ix * 374761393 + iy * 668265263 + iz * 1440662683 + np.int64(seed) * 1274126177
        n = (n ^ (n >> 13)) * 1274126177
        n = n ^ (n >> 16)
    return (n & 0xFFFFFF).astype(np.float32) / np.float32(0x1000000)


@lru_cache(maxsize=64)
def _lattice(seed: int) -> np.ndarray:
    """A periodic 32^3 lattice of uniform random values (the noise's control points), cached per seed."""
    return np.random.default_rng(seed & 0x7FFFFFFF).random((32, 32, 32), dtype=np.float32)


_REMAP_W = 1024  # cv2.remap wants maps under 32767 pixels a side: N lookups go in rows of this width


@lru_cache(maxsize=64)
def _noise_image(seed: int) -> np.ndarray:
    """`_lattice(seed)` laid out for cv2.remap: float32[32 * 33, 32, 2] where rows k * 33 + x (x = 0..32, row 32
    repeating row 0) hold z slices k (channel 0) and k + 1 (channel 1), columns are y (wrapped by cv2)."""
    lat = _lattice(seed)
    img = np.empty((32, 33, 32, 2), np.float32)
    xs = np.r_[np.arange(32), 0]
    img[..., 0] = lat[xs].transpose(2, 0, 1)
    img[..., 1] = np.roll(lat, -1, axis=2)[xs].transpose(2, 0, 1)
    img = img.reshape(32 * 33, 32, 2)
    img.setflags(write=False)
    return img


def _lerp_lattice(seed: int, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Trilinear interpolation of the periodic lattice at float32[N] lattice coordinates: x / y bilinearly by
    cv2.remap on two z slices at once (weights in 1/32 steps), then a linear blend in z."""
    n = len(x)
    m = -(-n // _REMAP_W) * _REMAP_W
    fz = np.floor(z)
    row = np.zeros(m, np.float32)
    col = np.zeros(m, np.float32)
    r = row[:n]
    np.multiply(fz.astype(np.int32) & 31, 33, out=r, casting="unsafe")
    r += x
    r -= np.float32(32.0) * np.floor(x * np.float32(1 / 32))
    col[:n] = y
    if n and float(np.abs(col[:n]).max()) > 30000.0:  # cv2 keeps integer pixel positions in int16
        col[:n] -= np.float32(32.0) * np.floor(col[:n] * np.float32(1 / 32))
    fz = np.subtract(z, fz, out=fz)
    both = cv2.remap(_noise_image(seed), col.reshape(-1, _REMAP_W), row.reshape(-1, _REMAP_W), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_WRAP).reshape(-1, 2)[:n]
    v0 = both[:, 0]
    return v0 + fz * (both[:, 1] - v0)


def value_noise(p: np.ndarray, seed: int = 0, *, octaves: int = 2) -> np.ndarray:
    """Smooth 3D value noise (fractal sum of `octaves`), float32[N] in [0, 1], for points float[N, 3] in lattice
    units (period 32). Trilinear interpolation of a cached random lattice."""
    q = np.asarray(p, np.float32)
    x, y, z = (np.ascontiguousarray(q[:, i]) for i in range(3))
    total = np.zeros(len(q), np.float32)
    amp, norm = 1.0, 0.0
    for o in range(octaves):
        if o:
            s = np.float32(2.03**o)
            x, y, z = q[:, 0] * s, q[:, 1] * s, q[:, 2] * s
        v = _lerp_lattice(seed + 7919 * o, x, y, z)
        total += v if amp == 1.0 else np.float32(amp) * v
        norm += amp
        amp *= 0.5
    total *= np.float32(1.0 / norm)
    return total


def albedo_at(material: Material, p_local: np.ndarray) -> np.ndarray:
    """Albedo of `material` at surface points.

    Args:
        material: the surface's material.
        p_local: float[N, 3] points in the object's (or support's) own frame, metres.

    Returns:
        float32[N, 3] linear RGB in [0, 1].
    """
    n = len(p_local)
    a = np.asarray(material.albedo, np.float32)
    b = np.asarray(material.color2, np.float32)
    if material.texture == "none" or n == 0:
        return np.broadcast_to(a, (n, 3)).copy()
    q = np.asarray(p_local, np.float32) / np.float32(material.texture_scale)
    seed = material.texture_seed
    kind = material.texture
    if kind == "noise":
        t = value_noise(q, seed, octaves=2)[:, None]
        out = a + (b - a) * np.clip((t - 0.3) * 1.6, 0, 1)
    elif kind == "stripes":
        t = 0.5 + 0.5 * np.sin(2 * np.pi * q[:, 2] + 0.7 * np.sin(q[:, 0] * 3.1))
        out = a + (b - a) * (t > 0.5)[:, None]
    elif kind == "checker":
        parity = (np.floor(q[:, 0]) + np.floor(q[:, 1]) + np.floor(q[:, 2])).astype(np.int64) & 1
        out = np.where(parity[:, None] == 1, b, a)
    elif kind == "blocks":  # printed packaging: base colour, patches of the second colour, white print
        cells = np.floor(q * np.array([1.0, 1.0, 2.5])).astype(np.int64)
        h = _hash3(cells[:, 0], cells[:, 1], cells[:, 2], seed)
        fine = _hash3(*np.floor(q * 6.0).astype(np.int64).T, seed + 1)
        out = np.where((h > 0.55)[:, None], b, a)
        out = np.where(((h > 0.85) & (fine > 0.35))[:, None], np.float32(0.92), out)
    elif kind == "wood":  # planks along x with wavy growth rings and fine grain
        plank = np.floor(q[:, 1] / 7.0).astype(np.int64)
        ring = q[:, 1] + 1.4 * value_noise(q * np.float32([0.04, 0.5, 0.5]), seed, octaves=1) + 3.7 * plank
        t = (ring - np.floor(ring)) ** 4
        tone = 0.85 + 0.3 * _hash3(plank, np.zeros_like(plank), np.zeros_like(plank), seed)
        grain = 0.9 + 0.1 * value_noise(q * np.float32([0.3, 6.0, 6.0]), seed + 3, octaves=1)
        out = (a + (b - a) * t[:, None]) * (tone * grain)[:, None]
    elif kind == "tiles":
        fx, fy = q[:, 0] - np.floor(q[:, 0]), q[:, 1] - np.floor(q[:, 1])
        grout = (fx < 0.03) | (fy < 0.03)
        h = _hash3(np.floor(q[:, 0]).astype(np.int64), np.floor(q[:, 1]).astype(np.int64), np.zeros(n, np.int64), seed)
        tile = a * (0.85 + 0.3 * h[:, None]) * (0.9 + 0.1 * value_noise(q * 4.0, seed + 5, octaves=1))[:, None]
        out = np.where(grout[:, None], b, tile)
    else:  # pragma: no cover - guarded by Material.__post_init__
        raise ValueError(f"unknown texture {kind!r}")
    out = np.asarray(out, np.float32)
    if material.band is not None:
        z = p_local[:, 2]
        inside = (z >= material.band[0]) & (z <= material.band[1])
        out = np.where(inside[:, None], out, a)
    return np.clip(out, 0.0, 1.0).astype(np.float32)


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
        albedo: float[N, 3] linear RGB. specular, shininess: float[N] per point.
        lights: the scene's point lights.
        shadows: float[N, L] visibility of each light in [0, 1] (1 = lit).
        ambient: hemispherical ambient level (sky from +z, half as much from below).

    Returns:
        float32[N, 3] linear RGB (may exceed 1 on highlights; tone-mapped by `to_srgb8`).
    """
    sky = np.float32(0.75 * ambient) + np.float32(0.25 * ambient) * normals[:, 2:3]
    col = albedo * sky
    for li, light in enumerate(lights):
        to_l = np.asarray(light.position, np.float32) - points
        dist2 = np.einsum("ij,ij->i", to_l, to_l)
        l_dir = to_l * (1.0 / np.sqrt(np.maximum(dist2, 1e-12)))[:, None]
        scale = shadows[:, li] * np.float32(light.intensity) / (1.0 + 0.15 * dist2)
        ndl = np.clip(np.einsum("ij,ij->i", normals, l_dir), 0.0, None)
        h = l_dir + view_dirs
        ndh = np.clip(np.einsum("ij,ij->i", normals, h) / np.sqrt(np.maximum(np.einsum("ij,ij->i", h, h), 1e-12)), 0.0, 1.0)
        spec = specular * np.power(ndh, shininess) * (ndl > 0)
        col += (scale[:, None] * np.asarray(light.color, np.float32)) * (albedo * ndl[:, None] + spec[:, None])
    return col.astype(np.float32, copy=False)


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
    x = np.maximum(np.asarray(linear, np.float32), np.float32(0.0))
    idx = np.sqrt(x)
    idx *= np.float32(_SRGB_LUT_N / _SRGB_SQRT_MAX)
    np.minimum(idx, np.float32(_SRGB_LUT_N), out=idx)
    return _srgb_lut()[idx.astype(np.int32)]

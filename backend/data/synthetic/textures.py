"""Procedural solid textures of the synthetic renderer: albedo as a function of the surface point (pure numpy).

Textures are solid (3D) functions of the point in the object's own frame (metres), so no UV mapping is
needed; value noise interpolates a cached random lattice with cv2.remap. Colours are linear RGB in [0, 1].
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

from backend.data.synthetic.material import TEXTURES, Material
from backend.data.synthetic.vec3 import Cols

__all__ = ["TEXTURES", "albedo_at", "albedo_columns", "value_noise"]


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
    return _noise(tuple(np.ascontiguousarray(q[:, i]) for i in range(3)), seed, octaves)


def _noise(cols: tuple[np.ndarray, np.ndarray, np.ndarray], seed: int, octaves: int) -> np.ndarray:
    """`value_noise` of the points given as three float32[N] coordinate columns."""
    total = np.zeros(len(cols[0]), np.float32)
    amp, norm = 1.0, 0.0
    for o in range(octaves):
        x, y, z = cols if o == 0 else (c * np.float32(2.03**o) for c in cols)
        v = _lerp_lattice(seed + 7919 * o, x, y, z)
        total += v if amp == 1.0 else np.float32(amp) * v
        norm += amp
        amp *= 0.5
    total *= np.float32(1.0 / norm)
    return total


def _scaled(q: list[np.ndarray], s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Columns of q * s for coordinate columns q and a per-axis float32 scale (or one scalar)."""
    s = np.broadcast_to(np.asarray(s, np.float32), (3,))
    return tuple(q[k] * s[k] for k in range(3))


def albedo_at(material: Material, p_local: np.ndarray) -> np.ndarray:
    """Albedo of `material` at surface points.

    Args:
        material: the surface's material.
        p_local: float[N, 3] points in the object's (or support's) own frame, metres.

    Returns:
        float32[N, 3] linear RGB in [0, 1].
    """
    p = np.asarray(p_local)
    q = np.asarray(p, np.float32)
    cols = tuple(np.ascontiguousarray(q[:, k]) for k in range(3))
    out = np.empty((len(p), 3), np.float32)
    for c, col in enumerate(_albedo(material, cols, p[:, 2])):
        out[:, c] = col
    return out


def albedo_columns(material: Material, p_local: Cols) -> Cols:
    """`albedo_at` for points given as float32 (x, y, z) columns (object frame, metres); returns the R, G, B
    columns, float32[N] each."""
    return _albedo(material, p_local, p_local[2])


def _albedo(material: Material, p: Cols, z: np.ndarray) -> Cols:
    """Albedo columns at float32 point columns `p`; `z`: the points' z in the caller's precision (for `band`).

    Each colour channel is computed on its own column, in the arithmetic (and float types) of the broadcast
    (N, 3) expression in its comment, so the values do not depend on the layout."""
    n = len(p[0])
    a = np.asarray(material.albedo, np.float32)
    b = np.asarray(material.color2, np.float32)
    if material.texture == "none" or n == 0:
        return tuple(np.full(n, a[c], np.float32) for c in range(3))  # type: ignore[return-value]
    scale = np.float32(material.texture_scale)
    q = [c / scale for c in p]  # texture coordinates
    seed = material.texture_seed
    kind = material.texture
    if kind == "noise":  # a + (b - a) * clip((t - 0.3) * 1.6, 0, 1)
        t = _noise(tuple(q), seed, 2)
        t -= 0.3
        t *= 1.6
        np.clip(t, 0, 1, out=t)
        out = [a[c] + (b[c] - a[c]) * t for c in range(3)]
    elif kind == "stripes":  # a + (b - a) * (t > 0.5)
        t = 0.5 + 0.5 * np.sin(2 * np.pi * q[2] + 0.7 * np.sin(q[0] * 3.1))
        on = t > 0.5
        out = [a[c] + (b[c] - a[c]) * on for c in range(3)]
    elif kind == "checker":
        parity = (np.floor(q[0]) + np.floor(q[1]) + np.floor(q[2])).astype(np.int64) & 1
        out = [np.where(parity == 1, b[c], a[c]) for c in range(3)]
    elif kind == "blocks":  # printed packaging: base colour, patches of the second colour, white print
        qa = np.stack(q, axis=1)
        cells = np.floor(qa * np.array([1.0, 1.0, 2.5])).astype(np.int64)
        h = _hash3(cells[:, 0], cells[:, 1], cells[:, 2], seed)
        fine = _hash3(*np.floor(qa * 6.0).astype(np.int64).T, seed + 1)
        white = (h > 0.85) & (fine > 0.35)
        out = [np.where(white, np.float32(0.92), np.where(h > 0.55, b[c], a[c])) for c in range(3)]
    elif kind == "wood":  # planks along x with wavy growth rings and fine grain
        plank = np.floor(q[1] / 7.0).astype(np.int64)
        # ring = q_y + 1.4 * noise + 3.7 * plank (float64); t = frac(ring) ** 4
        ring = q[1] + 1.4 * _noise(_scaled(q, [0.04, 0.5, 0.5]), seed, 1) + 3.7 * plank
        t = (ring - np.floor(ring)) ** 4
        tone = 0.85 + 0.3 * _plank_hash(plank, seed)
        grain = 0.9 + 0.1 * _noise(_scaled(q, [0.3, 6.0, 6.0]), seed + 3, 1)
        tg = tone * grain
        out = [((a[c] + (b[c] - a[c]) * t) * tg).astype(np.float32) for c in range(3)]  # computed in float64
    elif kind == "tiles":  # grout lines of the second colour between tiles of varying brightness
        fx, fy = q[0] - np.floor(q[0]), q[1] - np.floor(q[1])
        grout = (fx < 0.03) | (fy < 0.03)
        h = _hash3(np.floor(q[0]).astype(np.int64), np.floor(q[1]).astype(np.int64), np.zeros(n, np.int64), seed)
        bright = 0.85 + 0.3 * h
        grain = 0.9 + 0.1 * _noise(_scaled(q, 4.0), seed + 5, 1)
        out = [np.where(grout, b[c], a[c] * bright * grain) for c in range(3)]
    else:  # pragma: no cover - guarded by Material.__post_init__
        raise ValueError(f"unknown texture {kind!r}")
    if material.band is not None:
        inside = (z >= material.band[0]) & (z <= material.band[1])
        out = [np.where(inside, out[c], a[c]) for c in range(3)]
    return tuple(np.clip(col, 0.0, 1.0, out=col) for col in out)  # type: ignore[return-value]


def _plank_hash(plank: np.ndarray, seed: int) -> np.ndarray:
    """`_hash3(plank, 0, 0, seed)`, hashing each plank number of the (small) range once."""
    if not len(plank):
        return np.zeros(0, np.float32)
    lo, hi = int(plank.min()), int(plank.max())
    if hi - lo > 4 * len(plank):
        return _hash3(plank, np.zeros_like(plank), np.zeros_like(plank), seed)
    k = np.arange(lo, hi + 1, dtype=np.int64)
    return _hash3(k, np.zeros_like(k), np.zeros_like(k), seed)[plank - lo]

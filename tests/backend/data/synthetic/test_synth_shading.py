"""Column-wise shading and textures: bit-identical to the textbook (N, 3) numpy expressions of the model."""

from __future__ import annotations

import numpy as np
import pytest

from backend.data.synthetic.shading import Light, Material, shade
from backend.data.synthetic.textures import (TEXTURES, _hash3, _lerp_lattice, albedo_at, albedo_columns,
                                             value_noise)
from backend.data.synthetic.vec3 import columns


def _noise_ref(p, seed, octaves):
    q = np.asarray(p, np.float32)
    total, amp, norm = np.zeros(len(q), np.float32), 1.0, 0.0
    for o in range(octaves):
        s = np.float32(2.03**o)
        v = _lerp_lattice(seed + 7919 * o, *(np.ascontiguousarray(q[:, i] * s) for i in range(3)))
        total += v if amp == 1.0 else np.float32(amp) * v
        norm += amp
        amp *= 0.5
    return total * np.float32(1.0 / norm)


def _albedo_ref(m: Material, p: np.ndarray) -> np.ndarray:
    n, a, b = len(p), np.asarray(m.albedo, np.float32), np.asarray(m.color2, np.float32)
    if m.texture == "none" or n == 0:
        return np.broadcast_to(a, (n, 3)).copy()
    q, seed = np.asarray(p, np.float32) / np.float32(m.texture_scale), m.texture_seed
    if m.texture == "noise":
        out = a + (b - a) * np.clip((_noise_ref(q, seed, 2)[:, None] - 0.3) * 1.6, 0, 1)
    elif m.texture == "stripes":
        out = a + (b - a) * (0.5 + 0.5 * np.sin(2 * np.pi * q[:, 2] + 0.7 * np.sin(q[:, 0] * 3.1)) > 0.5)[:, None]
    elif m.texture == "checker":
        parity = (np.floor(q[:, 0]) + np.floor(q[:, 1]) + np.floor(q[:, 2])).astype(np.int64) & 1
        out = np.where(parity[:, None] == 1, b, a)
    elif m.texture == "blocks":
        cells = np.floor(q * np.array([1.0, 1.0, 2.5])).astype(np.int64)
        h = _hash3(cells[:, 0], cells[:, 1], cells[:, 2], seed)
        fine = _hash3(*np.floor(q * 6.0).astype(np.int64).T, seed + 1)
        out = np.where((h > 0.55)[:, None], b, a)
        out = np.where(((h > 0.85) & (fine > 0.35))[:, None], np.float32(0.92), out)
    elif m.texture == "wood":
        plank = np.floor(q[:, 1] / 7.0).astype(np.int64)
        ring = q[:, 1] + 1.4 * _noise_ref(q * np.float32([0.04, 0.5, 0.5]), seed, 1) + 3.7 * plank
        t = (ring - np.floor(ring)) ** 4
        tone = 0.85 + 0.3 * _hash3(plank, np.zeros_like(plank), np.zeros_like(plank), seed)
        grain = 0.9 + 0.1 * _noise_ref(q * np.float32([0.3, 6.0, 6.0]), seed + 3, 1)
        out = (a + (b - a) * t[:, None]) * (tone * grain)[:, None]
    else:  # tiles
        fx, fy = q[:, 0] - np.floor(q[:, 0]), q[:, 1] - np.floor(q[:, 1])
        h = _hash3(np.floor(q[:, 0]).astype(np.int64), np.floor(q[:, 1]).astype(np.int64), np.zeros(n, np.int64), seed)
        tile = a * (0.85 + 0.3 * h[:, None]) * (0.9 + 0.1 * _noise_ref(q * 4.0, seed + 5, 1))[:, None]
        out = np.where(((fx < 0.03) | (fy < 0.03))[:, None], b, tile)
    out = np.asarray(out, np.float32)
    if m.band is not None:
        out = np.where(((p[:, 2] >= m.band[0]) & (p[:, 2] <= m.band[1]))[:, None], out, a)
    return np.clip(out, 0.0, 1.0).astype(np.float32)


def _shade_ref(points, normals, view, albedo, specular, shininess, lights, shadows, ambient):
    col = albedo * (np.float32(0.75 * ambient) + np.float32(0.25 * ambient) * normals[:, 2:3])
    for li, light in enumerate(lights):
        to_l = np.asarray(light.position, np.float32) - points
        dist2 = np.einsum("ij,ij->i", to_l, to_l)
        l_dir = to_l * (1.0 / np.sqrt(np.maximum(dist2, 1e-12)))[:, None]
        scale = shadows[:, li] * np.float32(light.intensity) / (1.0 + 0.15 * dist2)
        ndl = np.clip(np.einsum("ij,ij->i", normals, l_dir), 0.0, None)
        h = l_dir + view
        ndh = np.clip(np.einsum("ij,ij->i", normals, h) / np.sqrt(np.maximum(np.einsum("ij,ij->i", h, h), 1e-12)), 0.0, 1.0)
        spec = specular * np.power(ndh, shininess) * (ndl > 0)
        col += (scale[:, None] * np.asarray(light.color, np.float32)) * (albedo * ndl[:, None] + spec[:, None])
    return col


@pytest.mark.parametrize("texture", TEXTURES)
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_albedo_matches_the_broadcast_expressions(texture, dtype):
    rng = np.random.default_rng(TEXTURES.index(texture))
    for band in (None, (-0.05, 0.08)):
        m = Material("x", tuple(rng.random(3)), texture, tuple(rng.random(3)), texture_scale=float(rng.uniform(0.005, 0.3)),
                     texture_seed=int(rng.integers(1 << 30)), band=band)
        for scale in (0.1, 2.0, 400.0):  # large coordinates exercise the lattice wrap-around
            p = (rng.standard_normal((3000, 3)) * scale).astype(dtype)
            ref = _albedo_ref(m, p)
            assert np.array_equal(albedo_at(m, p), ref)
            cols = albedo_columns(m, columns(p))
            if dtype == np.float32:
                assert np.array_equal(np.stack(cols, axis=1), ref)
    assert albedo_at(m, np.zeros((0, 3))).shape == (0, 3)


def test_value_noise_matches_the_octave_sum():
    p = np.random.default_rng(5).standard_normal((5000, 3)).astype(np.float32) * 50
    for octaves in (1, 2, 3):
        assert np.array_equal(value_noise(p, 17, octaves=octaves), _noise_ref(p, 17, octaves))


def test_shade_matches_the_broadcast_expressions():
    rng = np.random.default_rng(9)
    n = 70000  # more than one block
    points = rng.standard_normal((n, 3)).astype(np.float32)
    normals = rng.standard_normal((n, 3)).astype(np.float32)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    view = rng.standard_normal((n, 3)).astype(np.float32)
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    albedo = rng.random((n, 3), dtype=np.float32)
    spec, shin = rng.random(n, dtype=np.float32), rng.uniform(1, 80, n).astype(np.float32)
    lights = [Light((0.3, -0.2, 1.5), intensity=0.8), Light((-1.0, 0.5, 1.2), (1.0, 0.9, 0.8), intensity=0.4),
              Light((0.0, 1.0, 2.0), 0.7, intensity=0.3)]  # a grey light given as one number
    shadows = np.where(rng.random((n, 3)) < 0.3, 0.0, 1.0).astype(np.float32)
    out = shade(points, normals, view, albedo, spec, shin, lights, shadows, ambient=0.27)
    assert out.dtype == np.float32 and out.shape == (n, 3)
    assert np.array_equal(out, _shade_ref(points, normals, view, albedo, spec, shin, lights, shadows, 0.27))
    one = shade(points[:50], normals[:50], view[:50], albedo[:50], 0.3, 20.0, lights, shadows[:50], ambient=0.27)
    assert np.array_equal(one, _shade_ref(points[:50], normals[:50], view[:50], albedo[:50], 0.3, 20.0, lights,
                                          shadows[:50], 0.27).astype(np.float32))

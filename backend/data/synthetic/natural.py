"""The `natural` source domain: a stand-in for SA-1B, for pretraining `sam-tiny` and as the CKA reference.

Varied "natural-photo-like" 2D images: many objects of varied shape (ellipses, polygons, stars, smooth blobs,
rings, stripes-cut shapes), texture (flat, gradient, stripes, checks, spots, noise), colour and scale on textured
backgrounds, with occlusion (painter's order), soft drop shadows and a global lighting gradient. Instance masks are
the visible part of each object after occlusion. No depth (all zeros = missing).

Its low-level statistics differ from the robotic domains on purpose: saturated colours, strong textures on
objects and backgrounds, uniform lighting with no sensor noise, no grey tables, no transparency.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from backend.config_json import JsonConfig, require_int, require_number
from backend.data.frame import CameraIntrinsics, RGBDFrame

__all__ = ["NaturalConfig", "SHAPE_FAMILIES", "render_natural"]

SHAPE_FAMILIES = ("ellipse", "polygon", "star", "blob", "ring", "rectangle")


@dataclass(frozen=True)
class NaturalConfig(JsonConfig):
    """Parameters of the natural-image generator.

    Args:
        min_objects, max_objects: objects per image (uniform in the range; scaled down by `complexity`).
        min_scale, max_scale: object size as a fraction of the image's shorter side (log-uniform).
        min_visible_px: instances whose visible area falls below this many pixels are dropped from the labels
            (their pixels become background) — a prompt on them would be ill-posed.
        supersample: render at this multiple of the output size and downsample (anti-aliased edges).
    """

    min_objects: int = 3
    max_objects: int = 12
    min_scale: float = 0.08
    max_scale: float = 0.6
    min_visible_px: int = 30
    supersample: int = 2

    def __post_init__(self) -> None:
        c = "NaturalConfig"
        require_int(self.min_objects, c, "min_objects", lo=1, hi=1000)
        require_int(self.max_objects, c, "max_objects", lo=self.min_objects, hi=1000)
        require_number(self.min_scale, c, "min_scale", lo=1e-6, hi=1.5)
        require_number(self.max_scale, c, "max_scale", lo=self.min_scale, hi=1.5)
        require_int(self.min_visible_px, c, "min_visible_px", lo=1, hi=10**8)
        require_int(self.supersample, c, "supersample", lo=1, hi=4)


def _random_colour(rng: np.random.Generator) -> np.ndarray:
    """A saturated-ish random RGB colour, float[3] in 0..255."""
    hsv = np.array([[[rng.uniform(0, 180), rng.uniform(60, 255), rng.uniform(60, 255)]]], np.uint8)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0].astype(np.float32)


def _texture(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A random texture, float32[h, w, 3] in 0..255."""
    kind = rng.choice(["flat", "gradient", "stripes", "checks", "spots", "noise", "noise"])
    c1, c2 = _random_colour(rng), _random_colour(rng)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    if kind == "flat":
        t = np.zeros((h, w), np.float32)
    elif kind == "gradient":
        a = rng.uniform(0, 2 * np.pi)
        t = (np.cos(a) * xx + np.sin(a) * yy)
        t = (t - t.min()) / max(float(np.ptp(t)), 1e-6)
    elif kind == "stripes":
        a, period = rng.uniform(0, np.pi), rng.uniform(4, 30)
        t = 0.5 + 0.5 * np.sign(np.sin((np.cos(a) * xx + np.sin(a) * yy) * 2 * np.pi / period))
    elif kind == "checks":
        s = rng.uniform(4, 24)
        t = ((np.floor(xx / s) + np.floor(yy / s)) % 2).astype(np.float32)
    elif kind == "spots":
        t = np.zeros((h, w), np.float32)
        for _ in range(int(rng.integers(5, 40))):
            cv2.circle(t, (int(rng.uniform(0, w)), int(rng.uniform(0, h))), int(rng.uniform(2, 10)), 1.0, -1)
    else:  # smooth value noise at a random scale
        cell = rng.uniform(4, 40)
        gh, gw = max(int(h / cell), 1) + 2, max(int(w / cell), 1) + 2
        t = cv2.resize(rng.random((gh, gw)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
        t = np.clip(t, 0, 1)
    tex = c1[None, None] * (1 - t[..., None]) + c2[None, None] * t[..., None]
    if rng.random() < 0.5:  # fine grain
        tex += rng.normal(0, rng.uniform(2, 12), (h, w, 1)).astype(np.float32)
    return tex


def _shape_mask(rng: np.random.Generator, family: str, h: int, w: int, size: float) -> np.ndarray:
    """A binary mask uint8[h, w] of one shape of the given family and size (pixels), at a random place."""
    m = np.zeros((h, w), np.uint8)
    cx, cy = rng.uniform(-0.1 * w, 1.1 * w), rng.uniform(-0.1 * h, 1.1 * h)
    r = size / 2
    angle = rng.uniform(0, 360)
    if family == "ellipse":
        axes = (max(int(r), 2), max(int(r * rng.uniform(0.3, 1.0)), 2))
        cv2.ellipse(m, (int(cx), int(cy)), axes, angle, 0, 360, 1, -1)
    elif family == "rectangle":
        box = cv2.boxPoints(((cx, cy), (2 * r, 2 * r * rng.uniform(0.2, 1.0)), angle))
        cv2.fillPoly(m, [box.astype(np.int32)], 1)
    elif family in ("polygon", "star", "blob"):
        n = {"polygon": int(rng.integers(3, 9)), "star": int(rng.integers(4, 9)) * 2, "blob": 48}[family]
        th = np.sort(rng.uniform(0, 2 * np.pi, n)) if family == "polygon" else np.linspace(0, 2 * np.pi, n, endpoint=False)
        if family == "star":
            rad = np.where(np.arange(n) % 2 == 0, r, r * rng.uniform(0.35, 0.6))
        elif family == "blob":
            rad = np.full(n, r, np.float64)
            for k in range(2, 6):
                rad += r * rng.uniform(0, 0.25 / k * 2) * np.cos(k * th + rng.uniform(0, 2 * np.pi))
        else:
            rad = r * rng.uniform(0.6, 1.0, n)
        pts = np.stack([cx + rad * np.cos(th + np.deg2rad(angle)), cy + rad * np.sin(th + np.deg2rad(angle))], 1)
        cv2.fillPoly(m, [pts.astype(np.int32)], 1)
    elif family == "ring":
        thick = max(int(r * rng.uniform(0.2, 0.5)), 2)
        cv2.circle(m, (int(cx), int(cy)), max(int(r - thick / 2), 2), 1, thick)
    else:
        raise ValueError(f"unknown shape family {family!r}")
    return m


def render_natural(
    rng: np.random.Generator,
    *,
    width: int = 640,
    height: int = 480,
    complexity: float = 1.0,
    config: NaturalConfig = NaturalConfig(),
) -> RGBDFrame:
    """Render one natural-domain image with instance and family labels.

    Args:
        rng: the random generator (the frame is a pure function of its state).
        width, height: output size in pixels.
        complexity: 0..1, scales the object count from `min_objects` up to `max_objects` (a curriculum knob).
        config: generator parameters.

    Returns:
        RGBDFrame with rgb uint8[H,W,3], depth all 0 (missing), instances int32[H,W] (0 = background,
        1..N visible objects in back-to-front order), semantic int32[H,W] (1 + index in SHAPE_FAMILIES), and
        intrinsics of a nominal 60-degree camera (the image has no geometry).
    """
    if not 0.0 <= complexity <= 1.0:
        raise ValueError(f"complexity must be in [0, 1], got {complexity}")
    s = config.supersample
    h, w = height * s, width * s
    img = _texture(rng, h, w)
    inst = np.zeros((h, w), np.int32)
    sem = np.zeros((h, w), np.int32)
    hi = config.min_objects + int(round(complexity * (config.max_objects - config.min_objects)))
    n_obj = int(rng.integers(config.min_objects, hi + 1))
    short = min(h, w)
    for k in range(1, n_obj + 1):
        fam_idx = int(rng.integers(len(SHAPE_FAMILIES)))
        size = short * float(np.exp(rng.uniform(np.log(config.min_scale), np.log(config.max_scale))))
        m = _shape_mask(rng, SHAPE_FAMILIES[fam_idx], h, w, size).astype(bool)
        if m.sum() < config.min_visible_px * s * s:
            continue
        ys, xs = np.nonzero(m)
        y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
        if rng.random() < 0.6:  # soft drop shadow below the object (blurred within a margin of its box)
            dx, dy = (int(v) for v in rng.uniform(-0.08, 0.08, 2) * size)
            sigma = max(size * 0.05, 1.0)
            pad = int(3 * sigma) + 1
            sy0, sy1 = max(y0 + dy - pad, 0), min(y1 + dy + pad, h)
            sx0, sx1 = max(x0 + dx - pad, 0), min(x1 + dx + pad, w)
            if sy1 > sy0 and sx1 > sx0:
                sh = np.zeros((sy1 - sy0, sx1 - sx0), np.float32)  # sh[y, x] = m[y - dy, x - dx]
                cy0, cy1 = max(sy0 - dy, 0), min(sy1 - dy, h)
                cx0, cx1 = max(sx0 - dx, 0), min(sx1 - dx, w)
                if cy1 > cy0 and cx1 > cx0:
                    oy, ox = cy0 - (sy0 - dy), cx0 - (sx0 - dx)
                    sh[oy:oy + cy1 - cy0, ox:ox + cx1 - cx0] = m[cy0:cy1, cx0:cx1]
                sh = cv2.GaussianBlur(sh, (0, 0), sigma)
                img[sy0:sy1, sx0:sx1] *= (1 - 0.45 * sh)[..., None]
        bh, bw = y1 - y0, x1 - x0
        tex = _texture(rng, bh, bw)  # only the object's bounding box is textured
        if rng.random() < 0.5:  # shading across the object
            yy, xx = np.mgrid[0:bh, 0:bw].astype(np.float32)
            a = rng.uniform(0, 2 * np.pi)
            g = np.cos(a) * (xx - xx.mean()) + np.sin(a) * (yy - yy.mean())
            tex *= (1 + 0.35 * g / max(float(np.abs(g).max()), 1e-6))[..., None]
        mb = m[y0:y1, x0:x1]
        img[y0:y1, x0:x1][mb] = tex[mb]
        inst[m] = k
        sem[m] = fam_idx + 1
    # lighting gradient over the whole image
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    a = rng.uniform(0, 2 * np.pi)
    g = (np.cos(a) * xx / w + np.sin(a) * yy / h)
    img *= (1 + rng.uniform(0, 0.3) * (g - g.mean()))[..., None]
    rgb = np.clip(img, 0, 255)
    if s > 1:
        rgb = cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)
        inst = cv2.resize(inst, (width, height), interpolation=cv2.INTER_NEAREST)
        sem = cv2.resize(sem, (width, height), interpolation=cv2.INTER_NEAREST)
    # relabel: drop tiny visible remnants, renumber 1..N
    ids, counts = np.unique(inst, return_counts=True)
    out_inst = np.zeros_like(inst)
    out_sem = np.zeros_like(sem)
    new = 0
    for i, c in zip(ids, counts):
        if i == 0 or c < config.min_visible_px:
            continue
        new += 1
        sel = inst == i
        out_inst[sel] = new
        out_sem[sel] = sem[sel]
    f = 0.5 * width / np.tan(np.deg2rad(30))
    intr = CameraIntrinsics(f, f, (width - 1) / 2, (height - 1) / 2, width, height)
    return RGBDFrame(
        rgb=rgb.astype(np.uint8),
        depth=np.zeros((height, width), np.float32),
        intrinsics=intr,
        instances=out_inst,
        semantic=out_sem,
        meta={"domain": "natural", "complexity": complexity},
    )

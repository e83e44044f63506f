"""Colours for the studio: per-point colour modes, mask overlays and prompt markers (pure numpy)."""

from __future__ import annotations

import cv2
import numpy as np

__all__ = [
    "MODEL_COLORS",
    "model_color",
    "instance_palette",
    "colorize_depth",
    "colorize_instances",
    "colorize_mask",
    "colorize_disagreement",
    "overlay_mask",
    "draw_prompt",
]

# One colour per compared model column (and its mask in the point cloud), in column order.
MODEL_COLORS: tuple[tuple[int, int, int], ...] = (
    (255, 196, 0),  # amber
    (0, 200, 255),  # cyan
    (255, 64, 160),  # magenta
    (80, 230, 80),  # green
    (160, 110, 255),  # violet
    (255, 120, 40),  # orange
)


_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


def model_color(i: int) -> tuple[int, int, int]:
    """Colour of the i-th compared model."""
    return MODEL_COLORS[i % len(MODEL_COLORS)]


def instance_palette(n: int) -> np.ndarray:
    """uint8[n + 1, 3]: grey for 0 (background), then well-spread saturated colours (golden-ratio hues)."""
    h = (np.arange(n + 1) * 0.618033988749895) % 1.0
    s, v = 0.75, 0.95
    i = np.floor(h * 6).astype(int)
    f = h * 6 - i
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    table = np.stack([
        np.choose(i % 6, [v, q, p, p, t, v]),
        np.choose(i % 6, [t, v, v, q, p, p]),
        np.choose(i % 6, [p, p, t, v, v, q]),
    ], axis=1)
    out = (table * 255).astype(np.uint8)
    out[0] = (70, 70, 70)
    return out


def colorize_depth(z: np.ndarray, *, lo: float | None = None, hi: float | None = None) -> np.ndarray:
    """uint8[N, 3] turbo-like colours of depths (metres): near = red, far = blue; 0 = missing -> black."""
    z = np.asarray(z, np.float64)
    valid = z > 0
    if not valid.any():
        return np.zeros(z.shape + (3,), np.uint8)
    lo = float(np.percentile(z[valid], 2)) if lo is None else lo
    hi = float(np.percentile(z[valid], 98)) if hi is None else hi
    t = np.clip((z - lo) / max(hi - lo, 1e-6), 0, 1)
    t = 1.0 - t  # near = warm
    r = np.clip(1.5 - np.abs(4 * t - 3), 0, 1)
    g = np.clip(1.5 - np.abs(4 * t - 2), 0, 1)
    b = np.clip(1.5 - np.abs(4 * t - 1), 0, 1)
    out = (np.stack([r, g, b], axis=-1) * 255).astype(np.uint8)
    out[~valid] = 0
    return out


def colorize_instances(ids: np.ndarray) -> np.ndarray:
    """uint8[..., 3] colours of instance ids (0 = background in grey)."""
    ids = np.asarray(ids)
    n = int(ids.max()) if ids.size else 0
    return instance_palette(max(n, 1))[np.clip(ids, 0, None)]


def colorize_mask(base: np.ndarray, inside: np.ndarray, color, *, alpha: float = 0.65) -> np.ndarray:
    """uint8[N, 3]: `base` colours, dimmed outside the mask and tinted with `color` inside it."""
    base = np.asarray(base, np.float32)
    out = base * 0.7
    c = np.asarray(color, np.float32)
    out[inside] = (1 - alpha) * base[inside] + alpha * c
    return out.astype(np.uint8)


def colorize_disagreement(base: np.ndarray, votes: np.ndarray, n_models: int) -> np.ndarray:
    """uint8[N, 3]: where models disagree (some but not all say object) in red, agreement-object in green."""
    base = np.asarray(base, np.float32) * 0.35
    votes = np.asarray(votes)
    out = base.copy()
    if n_models == 0:
        return out.astype(np.uint8)
    agree = votes == n_models
    dis = (votes > 0) & ~agree
    out[agree] = 0.4 * out[agree] + 0.6 * np.array([60, 220, 90], np.float32)
    out[dis] = 0.2 * out[dis] + 0.8 * np.array([255, 40, 40], np.float32)
    return out.astype(np.uint8)


def overlay_mask(rgb: np.ndarray, mask: np.ndarray | None, color, *, alpha: float = 0.5,
                 outline: bool = True) -> np.ndarray:
    """uint8[H, W, 3] RGB with a translucent mask and (optionally) its 1-px outline in `color` (mask pixels
    with a 4-neighbour outside the mask; the image border counts as outside). Only the mask's pixels are touched."""
    out = np.array(rgb, dtype=np.uint8, copy=True)
    if mask is None or not mask.any():
        return out
    m = np.ascontiguousarray(mask, dtype=bool)
    out[m] = ((1 - alpha) * out[m].astype(np.float32) + alpha * np.asarray(color, np.float32)).astype(np.uint8)
    if outline:
        mu = m.view(np.uint8)
        inner = cv2.erode(mu, _CROSS, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        out[(mu & (inner ^ 1)).view(bool)] = color
    return out


def draw_prompt(img: np.ndarray, points: np.ndarray, labels: np.ndarray, box=None, *, radius: int | None = None
                ) -> np.ndarray:
    """A copy of `img` with positive points (green), negative points (red) and the box (white) drawn on it."""
    out = np.array(img, copy=True)
    h, w = out.shape[:2]
    r = radius or max(2, round(min(h, w) / 80))
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    disk = xx * xx + yy * yy <= r * r
    ring = disk & (xx * xx + yy * yy > (r - 1.5) ** 2)
    for (x, y), lab in zip(np.asarray(points).reshape(-1, 2), np.asarray(labels).reshape(-1)):
        cx, cy = int(round(x)), int(round(y))
        ys, xs = yy[disk] + cy, xx[disk] + cx
        ok = (ys >= 0) & (ys < h) & (xs >= 0) & (xs < w)
        out[ys[ok], xs[ok]] = (40, 220, 60) if lab == 1 else (235, 40, 40)
        ys, xs = yy[ring] + cy, xx[ring] + cx
        ok = (ys >= 0) & (ys < h) & (xs >= 0) & (xs < w)
        out[ys[ok], xs[ok]] = (255, 255, 255)
    if box is not None:
        x1, y1, x2, y2 = (int(round(v)) for v in box)
        x1, x2 = np.clip([x1, x2 - 1], 0, w - 1)
        y1, y2 = np.clip([y1, y2 - 1], 0, h - 1)
        out[y1, x1:x2 + 1] = out[y2, x1:x2 + 1] = (255, 255, 255)
        out[y1:y2 + 1, x1] = out[y1:y2 + 1, x2] = (255, 255, 255)
    return out

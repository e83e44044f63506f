"""The colour-guided mask refinement: against the filter's direct formula, its shortcuts, and what it is for."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import backend.models.refine as refine
from backend.models.preprocess import geometry, upscale_logits
from backend.models.refine import GuidedRefineConfig, guide_stats, guided_filter, refine_logits, refine_masks


def _reference(I: np.ndarray, p: np.ndarray, r: int, eps: float) -> np.ndarray:
    """He et al.'s guided filter with a colour guide, window by window (mirrored borders), for small images."""
    H, W = p.shape
    idx = lambda n: np.abs(np.arange(-r, n + r))  # noqa: E731 - reflect-101 indices
    iy = idx(H).copy()
    iy[iy >= H] = 2 * (H - 1) - iy[iy >= H]
    ix = idx(W).copy()
    ix[ix >= W] = 2 * (W - 1) - ix[ix >= W]
    Ip, pp = I[iy][:, ix], p[iy][:, ix]
    a = np.zeros((H, W, 3))
    b = np.zeros((H, W))
    for y in range(H):
        for x in range(W):
            wi = Ip[y:y + 2 * r + 1, x:x + 2 * r + 1].reshape(-1, 3).astype(np.float64)
            wp = pp[y:y + 2 * r + 1, x:x + 2 * r + 1].reshape(-1).astype(np.float64)
            mu, mp = wi.mean(0), wp.mean()
            cov = (wi - mu).T @ (wi - mu) / len(wi)
            a[y, x] = np.linalg.solve(cov + eps * np.eye(3), (wi * wp[:, None]).mean(0) - mu * mp)
            b[y, x] = mp - a[y, x] @ mu
    ap = np.pad(a, ((r, r), (r, r), (0, 0)), mode="reflect")
    bp = np.pad(b, r, mode="reflect")
    ma = np.stack([[ap[y:y + 2 * r + 1, x:x + 2 * r + 1].mean((0, 1)) for x in range(W)] for y in range(H)])
    mb = np.array([[bp[y:y + 2 * r + 1, x:x + 2 * r + 1].mean() for x in range(W)] for y in range(H)])
    return (ma * I).sum(-1) + mb


def test_matches_the_guided_filter_formula_window_by_window(monkeypatch):
    monkeypatch.setattr(refine, "OFF_OBJECT", -np.inf)  # the whole frame (the shortcut is tested below)
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (18, 22, 3), dtype=np.uint8)
    p = rng.random((18, 22)).astype(np.float32)
    cfg = GuidedRefineConfig(radius=2, eps=1e-2, subsample=1)
    got = guided_filter(p, guide_stats(rgb, cfg))
    want = _reference(rgb.astype(np.float64) / 255, p.astype(np.float64), 2, 1e-2)
    np.testing.assert_allclose(got, want, atol=2e-4)


def _scene(h=120, w=160, edge=83):
    """Two colours split at column `edge` and the coarse logits of a mask whose edge is 6 px off, blurred."""
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[:, :edge] = (200, 60, 40)
    rgb[:, edge:] = (30, 90, 180)
    truth = np.zeros((h, w), bool)
    truth[:, :edge] = True
    geo = geometry((h, w), 96)
    xs = (np.arange(24) + 0.5) * (w / 24) - 0.5  # centres of a 24-wide low-res grid over the frame width
    row = (edge - 6 - xs) / 4.0  # positive left of a boundary 6 px short of the colour edge
    low = torch.tensor(np.tile(row, (24, 1)), dtype=torch.float32)
    return rgb, truth, geo, low


def test_the_refined_edge_follows_the_colour_edge():
    rgb, truth, geo, low = _scene()
    bilinear = (upscale_logits(low, geo) > 0).numpy()
    refined = refine_masks(low[None], geo, guide_stats(rgb, GuidedRefineConfig(radius=8, subsample=2)))[0]
    iou = lambda m: (m & truth).sum() / (m | truth).sum()  # noqa: E731
    assert iou(bilinear) < 0.95  # 6 of 83 columns missing
    assert iou(refined) > 0.99 and refined.shape == truth.shape


@pytest.mark.parametrize("hw", [(480, 640), (122, 161)])  # exactly 4x the coarse grid, and not
def test_bounding_box_shortcut_equals_the_whole_frame(monkeypatch, hw):
    rng = np.random.default_rng(1)
    H, W = hw
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    rgb[H // 4: H // 2, W // 3: W // 2] = (250, 20, 20)
    stats = guide_stats(rgb, GuidedRefineConfig())
    geo = geometry((H, W), 64)
    low = torch.full((2, 16, 16), -12.0)
    low[0, 3:6, 4:7] = 9.0  # a small object: the shortcut fills in a small box only
    low[1, 1:12, 2:14] = 9.0
    fast = refine_logits(low, geo, stats)
    monkeypatch.setattr(refine, "OFF_OBJECT", -np.inf)  # every cell counts as on an object: the whole frame
    full = refine_logits(low, geo, stats)
    assert ((fast > 0.5) == (full > 0.5)).all()
    inside = fast != 0
    np.testing.assert_allclose(fast[inside], full[inside], atol=1e-4)
    assert inside[0].sum() < inside[1].sum()  # boxes sized to the masks
    if H == 480:
        assert inside[0].mean() < 0.5  # most of a camera frame skipped for a small object


def test_config_and_shapes_are_checked():
    with pytest.raises(ValueError, match=r"GuidedRefineConfig.radius must be an integer in \[4, "):
        GuidedRefineConfig(radius=2, subsample=4)
    with pytest.raises(ValueError, match="GuidedRefineConfig.eps must be a number"):
        GuidedRefineConfig(eps=0)
    stats = guide_stats(np.zeros((40, 40, 3), np.uint8), GuidedRefineConfig())
    with pytest.raises(ValueError, match=r"masks are for a \(30, 40\) frame"):
        refine_logits(torch.zeros(1, 16, 16), geometry((30, 40), 64), stats)
    with pytest.raises(ValueError, match="HxWx3"):
        guide_stats(np.zeros((40, 40), np.uint8))

"""Losses: the Sobel boundary band, dice/BCE/edge terms and their combination."""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.training.losses import boundary_band, dice_loss, edge_loss, hard_iou, segmentation_loss


def _square(S=16, a=4, b=12):
    m = torch.zeros(S, S, dtype=torch.bool)
    m[a:b, a:b] = True
    return m


def test_band_is_two_pixels_straddling_the_edge():
    m = _square()
    band = boundary_band(m)
    row = band[8].numpy()  # a row through the middle of the square: band at x = 3,4 and 11,12
    assert list(np.nonzero(row)[0]) == [3, 4, 11, 12]
    assert not band[8, 6:10].any() and not band[0].any()
    assert boundary_band(m, width=4)[8].sum() == 8


@settings(max_examples=25, deadline=None)
@given(st.lists(st.booleans(), min_size=64, max_size=64))
def test_band_of_mask_equals_band_of_complement(bits):
    m = torch.tensor(bits).reshape(8, 8)
    assert torch.equal(boundary_band(m), boundary_band(~m))


def test_losses_are_small_for_a_confident_correct_mask_and_large_for_its_inverse():
    m = _square()[None]
    good = torch.where(m, 20.0, -20.0)
    assert dice_loss(good, m).item() < 0.01 and edge_loss(good, m).item() < 1e-6
    bad = -good
    assert dice_loss(bad, m).item() > 0.9 and edge_loss(bad, m).item() > 10
    assert hard_iou(good, m).item() == 1.0 and hard_iou(bad, m).item() == 0.0


def test_edge_term_only_sees_the_band_and_is_weighted():
    m = _square()[None]
    logits = torch.where(m, 5.0, -5.0)
    interior_wrong = logits.clone()
    interior_wrong[0, 7:9, 7:9] = -5.0  # wrong pixels far from the boundary: edge loss unchanged
    assert torch.allclose(edge_loss(interior_wrong, m), edge_loss(logits, m))
    edge_wrong = logits.clone()
    edge_wrong[0, 4, 4:12] = -5.0
    assert edge_loss(edge_wrong, m) > edge_loss(logits, m)
    l0 = segmentation_loss(edge_wrong, m, edge_weight=0.0)
    l1 = segmentation_loss(edge_wrong, m, edge_weight=0.5)
    torch.testing.assert_close(l1 - l0, 0.5 * edge_loss(edge_wrong, m))

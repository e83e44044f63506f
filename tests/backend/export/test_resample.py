"""The runtime's numpy resizes are torch's: antialiased bilinear (the image), bilinear (masks), nearest-exact
(depth), down and up."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from backend.export.resample import antialias_matrix, linear_matrix, nearest_exact_index, resize_planes


@pytest.mark.parametrize("hw,out", [((240, 320), (288, 384)), ((480, 640), (288, 384)), ((37, 53), (20, 91)),
                                    ((192, 192), (384, 384))])
def test_matrices_reproduce_torch_interpolate(hw, out):
    x = np.random.default_rng(0).random((3, *hw)).astype(np.float32) * 255
    t = torch.from_numpy(x)[None]
    aa = F.interpolate(t, size=out, mode="bilinear", align_corners=False, antialias=True)[0].numpy()
    np.testing.assert_allclose(resize_planes(x, antialias_matrix(hw[0], out[0]), antialias_matrix(hw[1], out[1])),
                               aa, atol=0.02)
    lin = F.interpolate(t, size=out, mode="bilinear", align_corners=False)[0].numpy()
    np.testing.assert_allclose(resize_planes(x, linear_matrix(hw[0], out[0]), linear_matrix(hw[1], out[1])),
                               lin, atol=0.02)
    near = F.interpolate(t[:, :1], size=out, mode="nearest-exact")[0, 0].numpy()
    np.testing.assert_array_equal(x[0][nearest_exact_index(hw[0], out[0])][:, nearest_exact_index(hw[1], out[1])], near)


def test_rows_are_partitions_of_unity():
    for m in (antialias_matrix(480, 288), antialias_matrix(100, 333), linear_matrix(77, 256), linear_matrix(256, 77)):
        np.testing.assert_allclose(m.sum(1), 1.0, atol=1e-12)
        assert (m >= 0).all()

"""Depth fusion: depth input geometry, normalisation, near-identity at init, gradients, checkpoint loading."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from backend.errors import CheckpointError
from backend.models.depth_fusion import DepthEncoder, DepthFusion, depth_input, load_depth_weights, normalise_depth


def test_depth_input_is_in_the_padded_input_frame():
    d = np.full((48, 64), 0.8, np.float32)
    d[:, :10] = 0
    x = depth_input(d, 128)
    assert x.shape == (1, 128, 128) and x.dtype == torch.float32
    assert torch.all(x[:, 96:] == 0)  # padding rows are missing depth
    assert torch.all(x[0, :96, :20] == 0) and torch.allclose(x[0, :96, 20:128], torch.tensor(0.8))


def test_normalise_depth_zero_mean_on_valid_pixels_and_validity():
    torch.manual_seed(0)
    d = torch.rand(2, 1, 32, 32) + 0.5
    d[0, 0, :8] = 0
    z = normalise_depth(d)
    valid = d > 0
    assert torch.equal(z[:, 1:] > 0, valid)
    for b in range(2):
        v = z[b, 0][valid[b, 0]]
        assert abs(v.mean().item()) < 1e-4 and v.std(unbiased=False).item() == pytest.approx(1.0, abs=1e-3)
        assert torch.all(z[b, 0][~valid[b, 0]] == 0)
    flat = normalise_depth(torch.full((1, 1, 8, 8), 2.0))  # constant depth: std floored, not a division by 0
    assert torch.all(torch.isfinite(flat)) and torch.all(flat[:, 0] == 0)


def test_encoder_has_resnet18_topology_and_embedding_size():
    enc = DepthEncoder(128, width=16)
    convs = [m for m in enc.stages.modules() if isinstance(m, torch.nn.Conv2d) and m.kernel_size == (3, 3)]
    assert len(convs) == 16  # 4 stages x 2 basic blocks x 2 convs (+ stem = ResNet-18's 17 conv layers)
    out = enc(torch.randn(2, 2, 128, 128), (16, 16))
    assert out.shape == (2, 128, 16, 16)


def test_fusion_starts_close_to_identity_and_trains():
    torch.manual_seed(0)
    fus = DepthFusion(128, width=8)
    f_rgb = torch.randn(2, 128, 16, 16)
    depth = torch.rand(2, 1, 128, 128) + 0.4
    out = fus(f_rgb, depth)
    rel = ((out - f_rgb).norm() / f_rgb.norm()).item()
    assert out.shape == f_rgb.shape and 0 < rel < 0.05
    (out - 3 * f_rgb).pow(2).mean().backward()
    for name in ("encoder.stem.0.weight", "w_f.weight", "gate.2.bias"):
        assert dict(fus.named_parameters())[name].grad.abs().sum() > 0, name


def test_load_depth_weights_roundtrip_and_errors(tmp_path):
    a, b = DepthFusion(64, width=8), DepthFusion(64, width=8)
    save_file({k: v.contiguous() for k, v in a.encoder.state_dict().items()}, str(tmp_path / "enc.safetensors"))
    load_depth_weights(b, tmp_path / "enc.safetensors", encoder_only=True)
    for k, v in a.encoder.state_dict().items():
        assert torch.equal(b.encoder.state_dict()[k], v)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_depth_weights(b, tmp_path / "missing.safetensors")
    (tmp_path / "bad.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(CheckpointError, match="not a readable"):
        load_depth_weights(b, tmp_path / "bad.safetensors")
    with pytest.raises(CheckpointError, match="width"):
        load_depth_weights(DepthFusion(64, width=16), tmp_path / "enc.safetensors", encoder_only=True)

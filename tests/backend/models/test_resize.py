"""resize_grid_tensors: a SAM state dict moved to another input size loads and keeps what it encodes."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch
from transformers import SamModel

from backend.errors import CheckpointError
from backend.models.registry import model_spec, sam_config
from backend.models.resize import resize_grid_tensors

SMALL = replace(model_spec("sam-tiny"), hidden=32, blocks=3, heads=2, global_attn=(1,), window=4, conv_stem=False,
                out_channels=32, decoder_mlp=64)


def _model(size: int, hidden: int = 32) -> SamModel:
    torch.manual_seed(0)
    return SamModel(sam_config(replace(SMALL, image_size=size, hidden=hidden))).eval()


def test_state_at_another_size_loads_strictly_and_only_grid_tensors_change():
    small, big = _model(64), _model(96)  # grids 8 -> 12 tokens
    state, changed = resize_grid_tensors(small.state_dict(), big.state_dict())
    assert sorted(changed) == ["vision_encoder.layers.1.attn.rel_pos_h", "vision_encoder.layers.1.attn.rel_pos_w",
                               "vision_encoder.pos_embed"]  # block 0 and 2 are windowed: their tables stay
    assert state["vision_encoder.pos_embed"].shape == (1, 12, 12, 32)
    assert state["vision_encoder.layers.1.attn.rel_pos_h"].shape == (23, 16)
    big.load_state_dict(state, strict=True)
    for k, v in small.state_dict().items():
        if k not in changed:
            assert torch.equal(state[k], v)
    with torch.no_grad():
        emb = big.get_image_embeddings(torch.randn(1, 3, 96, 96))
    assert emb.shape == (1, 32, 12, 12) and torch.isfinite(emb).all()


def test_interpolation_keeps_smooth_fields():
    small, big = _model(64), _model(128)
    st = small.state_dict()
    st["vision_encoder.pos_embed"] = torch.full_like(st["vision_encoder.pos_embed"], 0.25)
    d = torch.arange(15, dtype=torch.float32)[:, None].expand(15, 16)  # 2*8-1 relative distances, linear in distance
    st["vision_encoder.layers.1.attn.rel_pos_h"] = d.clone()
    out, _ = resize_grid_tensors(st, big.state_dict())
    assert torch.allclose(out["vision_encoder.pos_embed"], torch.tensor(0.25))
    r = out["vision_encoder.layers.1.attn.rel_pos_h"][:, 0]  # 31 entries, still increasing from ~0 to ~14
    assert r.shape == (31,) and (r[1:] >= r[:-1]).all() and r[0] < 0.5 and r[-1] > 13.5


def test_same_size_is_a_no_op_and_other_architectures_are_refused():
    m = _model(64)
    state, changed = resize_grid_tensors(m.state_dict(), m.state_dict())
    assert changed == [] and all(torch.equal(state[k], v) for k, v in m.state_dict().items())
    with pytest.raises(CheckpointError, match="another architecture"):
        resize_grid_tensors(m.state_dict(), _model(64, hidden=48).state_dict())

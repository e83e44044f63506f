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


def _state_at_128() -> dict[str, torch.Tensor]:
    """sam-tiny's state dict with the position embedding of a 128 px input (16 x 16 tokens)."""
    from backend.models.registry import build_model

    st = {k: v.clone() for k, v in build_model("sam-tiny").state_dict().items()}
    st["vision_encoder.pos_embed"] = torch.zeros(1, 16, 16, st["vision_encoder.pos_embed"].shape[-1])
    return st


def test_weights_from_another_input_size_are_refused_with_the_fix(tmp_path):
    from safetensors.torch import save_file

    from backend.models.registry import build_model
    from backend.models.state_dict import load_state_into
    from backend.training.pretrain import PretrainConfig, pretrain

    assert model_spec("sam-tiny").image_size != 128  # the fixture is a genuinely different size
    path = tmp_path / "old.safetensors"
    save_file(_state_at_128(), str(path))
    with pytest.raises(CheckpointError, match=r"another input size.*resize_embedded"):
        load_state_into(build_model("sam-tiny"), path)
    ck = tmp_path / "ws" / "pretrain" / "sam-tiny" / "checkpoint.pt"
    ck.parent.mkdir(parents=True)
    torch.save({"model": _state_at_128(), "optimizer": {}, "step": 3}, ck)
    with pytest.raises(CheckpointError, match=r"trained at 128 px input.*resize_embedded"):
        pretrain(PretrainConfig(steps=5), workspace=tmp_path / "ws", progress=False, weights_root=tmp_path / "w")


def test_resize_script_converts_shipped_weights_card_and_checkpoint(tmp_path):
    import importlib.util

    from safetensors.torch import save_file

    from backend.models.embedded import card_path, embedded_metrics, weights_path
    from backend.models.registry import build_model
    from backend.models.state_dict import load_state_into

    spec = importlib.util.spec_from_file_location("resize_embedded", "scripts/resize_embedded.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    root, ws = tmp_path / "w", tmp_path / "ws"
    root.mkdir()
    save_file(_state_at_128(), str(weights_path(root=root)))
    card_path(root=root).write_text('{"model": "sam-tiny", "step": 3, "eval": {"images": 1}, '
                                    '"curve": [{"step": 3, "point_miou": 0.1}]}')
    model = build_model("sam-tiny")
    names = [n for n, p in model.named_parameters() if p.requires_grad]
    i_pe, i_other = names.index("vision_encoder.pos_embed"), len(names) - 1
    ck = ws / "pretrain" / "sam-tiny" / "checkpoint.pt"
    ck.parent.mkdir(parents=True)
    torch.save({"model": _state_at_128(), "step": 3, "curve": [{"step": 3, "point_miou": 0.1}],
                "optimizer": {"state": {i_pe: {"exp_avg": torch.zeros(1)}, i_other: {"exp_avg": torch.ones(1)}},
                              "param_groups": []}}, ck)
    script.main(["--weights-root", str(root), "--workspace", str(ws), "--threads", "1"])
    load_state_into(build_model("sam-tiny"), weights_path(root=root))  # now fits the registry's input size
    card = embedded_metrics(root=root)
    S = model_spec("sam-tiny").image_size
    assert card["input_resized"] == [{"step": 3, "from_px": 128, "to_px": S}]
    assert [c["input_px"] for c in card["curve"]] == [128, S] and "camera_point_miou" in card["metrics"]
    out = torch.load(ck, weights_only=True)
    assert out["model"]["vision_encoder.pos_embed"].shape[1] == S // 8
    assert set(out["optimizer"]["state"]) == {i_other}  # the resized tensor's AdamW moments restart
    assert [c["input_px"] for c in out["curve"]] == [128, S]
    before = weights_path(root=root).read_bytes()
    script.main(["--weights-root", str(root), "--workspace", str(ws), "--threads", "1"])  # nothing left to do
    assert weights_path(root=root).read_bytes() == before

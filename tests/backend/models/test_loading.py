"""load_model / load_checkpoint / list_models on real files written to tmp: Meta .pth, safetensors, HF dirs."""

from __future__ import annotations

import pytest
import torch
from safetensors.torch import save_file
from transformers import SamModel

from backend.errors import CheckpointError, ModelError
from backend.models import embedded
from backend.models.loading import list_models, load_checkpoint, load_model, random_model
from backend.models.meta_convert import infer_architecture
from backend.models.registry import build_model
from tests.backend.models.sam_builders import TINY_META, truncate


def _embed(model: SamModel, seed: int = 0) -> torch.Tensor:
    size = model.config.vision_config.image_size
    x = torch.randn(1, 3, size, size, generator=torch.Generator().manual_seed(seed))
    with torch.no_grad():
        return model.get_image_embeddings(x)


def _save_safetensors(model: SamModel, path) -> None:
    save_file({k: v.detach().clone().contiguous() for k, v in model.state_dict().items()}, str(path))


def test_meta_pth_loads_converted_with_inferred_size(tmp_path, meta_sam):
    path = tmp_path / "sam_vit_tiny_test.pth"
    torch.save(meta_sam.state_dict(), path)
    handle = load_model(path)
    assert handle.info.kind == "real" and handle.info.pretrained and handle.info.name == "custom"
    assert "2 blocks, width 64" in handle.info.size and handle.info.source == str(path)
    assert handle.image_size == TINY_META["image"] and handle.low_res_size == 32
    x = torch.randn(1, 3, 128, 128, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        torch.testing.assert_close(handle.base.get_image_embeddings(x), meta_sam.image_encoder(x), atol=1e-4, rtol=1e-4)
    wrapped = tmp_path / "wrapped.pth"  # some trainers save {"model": state_dict}
    torch.save({"model": meta_sam.state_dict()}, wrapped)
    assert load_model(wrapped).info.size == handle.info.size


def test_safetensors_round_trip_of_sam_tiny_keeps_outputs(tmp_path, tiny):
    path = tmp_path / "mine.safetensors"
    _save_safetensors(tiny.base, path)
    handle = load_model(path)
    assert handle.info.name == "sam-tiny" and handle.info.kind == "real"
    assert handle.spec == tiny.spec
    torch.testing.assert_close(_embed(handle.base), _embed(tiny.base))
    assert handle.model_id != tiny.model_id


def test_hf_directories_load(tmp_path, meta_sam, tiny):
    # a standard SamModel saved with save_pretrained
    from backend.models.meta_convert import convert_meta_state_dict

    state = convert_meta_state_dict(meta_sam.state_dict())
    ref = SamModel(infer_architecture(state).config).eval()
    ref.load_state_dict(state)
    ref.save_pretrained(tmp_path / "hf")
    handle = load_model(tmp_path / "hf")
    torch.testing.assert_close(_embed(handle.base), _embed(ref))
    assert handle.info.kind == "real"
    # sam-tiny's conv stem is not a stock SamModel: still loads, with the right architecture
    tiny.base.save_pretrained(tmp_path / "tiny_hf")
    handle = load_model(tmp_path / "tiny_hf")
    assert handle.info.name == "sam-tiny"
    torch.testing.assert_close(_embed(handle.base), _embed(tiny.base))


@pytest.mark.parametrize("suffix", [".pth", ".safetensors"])
def test_truncated_files_name_the_file(tmp_path, meta_sam, suffix):
    path = tmp_path / f"broken{suffix}"
    if suffix == ".pth":
        torch.save(meta_sam.state_dict(), path)
    else:
        _save_safetensors(build_model("sam-tiny"), path)
    truncate(path)
    with pytest.raises(CheckpointError, match=f"broken\\{suffix}.*truncated"):
        load_model(path)


def test_wrong_files_say_what_was_expected(tmp_path, meta_sam):
    p = tmp_path / "list.pth"
    torch.save([1, 2, 3], p)
    with pytest.raises(CheckpointError, match="list.pth holds a list, not a SAM state dict"):
        load_checkpoint(p)
    p = tmp_path / "other.pth"
    torch.save({"encoder.weight": torch.zeros(2)}, p)
    with pytest.raises(CheckpointError, match="other.pth is not a SAM checkpoint"):
        load_checkpoint(p)
    state = dict(meta_sam.state_dict())
    del state["mask_decoder.iou_token.weight"]
    p = tmp_path / "partial.pth"
    torch.save(state, p)
    with pytest.raises(CheckpointError, match="partial.pth.*iou_token"):
        load_checkpoint(p)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_model(tmp_path / "nope.pth")
    (tmp_path / "empty_dir").mkdir()
    with pytest.raises(CheckpointError, match="without config.json"):
        load_model(tmp_path / "empty_dir")


def test_names_random_and_embedded(tmp_path, monkeypatch):
    monkeypatch.setattr(embedded, "WEIGHTS_DIR", tmp_path)  # never touch the real shipped weights
    with pytest.raises(CheckpointError, match="backend.training.pretrain"):
        load_model("sam-tiny")
    r = load_model("sam-tiny", allow_random=True)
    assert r.info.kind == "random" and not r.info.pretrained and "random init" in r.info.label
    entry = {m["name"]: m for m in list_models()}["sam-tiny"]
    assert entry["kind"] == "embedded" and entry["available"] is False and entry["metrics"] is None

    embedded.save_embedded(random_model("sam-tiny", seed=3).base, {"point_miou": 0.5, "step": 7})
    h = load_model("sam-tiny")
    assert h.info.kind == "embedded" and h.info.pretrained and h.info.label == "sam-tiny"
    assert h.info.metrics == {"point_miou": 0.5, "step": 7}
    entry = {m["name"]: m for m in list_models()}["sam-tiny"]
    assert entry["available"] is True and entry["metrics"]["step"] == 7
    embedded.save_embedded(random_model("sam-tiny", seed=3).base,
                           {"step": 9, "metrics": {"camera_point_miou": 0.4567, "camera_box_miou": 0.5}})
    entry = {m["name"]: m for m in list_models()}["sam-tiny"]
    assert "step 9" in entry["description"] and "point mIoU 0.46, box 0.50" in entry["description"]
    # float16 on disk, float32 in memory, same values as the model that was saved (to fp16 precision)
    torch.testing.assert_close(_embed(h.base), _embed(random_model("sam-tiny", seed=3).base), atol=5e-2, rtol=5e-2)


def test_random_models_are_seeded_labelled_and_leave_global_rng_alone():
    torch.manual_seed(123)
    before = torch.rand(1)
    torch.manual_seed(123)
    a = load_model("random:sam-tiny", seed=1)
    after = torch.rand(1)
    assert torch.equal(before, after)
    b = load_model("sam-tiny-random", seed=1)
    c = random_model("sam-tiny", seed=2)
    assert torch.equal(_embed(a.base), _embed(b.base)) and not torch.equal(_embed(a.base), _embed(c.base))
    assert a.model_id == b.model_id != c.model_id
    assert a.info.label == "sam-tiny [random init, not pretrained]"
    assert a.info.to_dict()["pretrained"] is False


def test_real_sizes_need_local_weights(tmp_path):
    with pytest.raises(CheckpointError, match="random:sam-vit-b"):
        load_model("sam-vit-b")
    with pytest.raises(ModelError, match="unknown model"):
        load_model("sam-vit-q")
    (tmp_path / "sam_vit_l_0b3195.pth").write_bytes(b"")
    models = {m["name"]: m for m in list_models(weights_dir=tmp_path)}
    assert models["sam-vit-l"]["available"] and models["sam-vit-l"]["path"].endswith("sam_vit_l_0b3195.pth")
    assert not models["sam-vit-b"]["available"]
    assert all(m["kind"] == "random" and "random init" in m["label"] for n, m in models.items() if n.startswith("random:"))
    with pytest.raises(CheckpointError, match="sam_vit_l_0b3195.pth"):
        load_model("sam-vit-l", weights_dir=tmp_path)


def test_shipped_weights_load_as_embedded():
    h = load_model("sam-tiny")
    assert h.info.kind == "embedded" and h.info.pretrained and h.info.name == "sam-tiny"
    assert h.info.metrics is not None and "metrics" in h.info.metrics
    entry = {m["name"]: m for m in list_models()}["sam-tiny"]
    assert entry["available"] and entry["metrics"] == h.info.metrics

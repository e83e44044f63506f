"""The exported encoder as the predictor's backend (onnxruntime, OpenVINO) gives the torch predictor's masks, is
exported once and reused, and the studio's engine builds predictors on it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from backend.api import Engine, EngineConfig
from backend.export.encoder import OnnxEncoder, encoder_folder
from backend.models.loading import at_input_size_handle, load_model
from backend.models.predictor import SamPredictor
from backend.models.prompt import Prompt
from tests.backend.models.sam_builders import make_frame

LORA = Path(__file__).resolve().parents[3] / "backend" / "models" / "weights" / "adapters" / "lora" / "adapter"


@pytest.mark.slow  # one ONNX trace of the encoder (sam-tiny run at 128 px to keep it cheap)
def test_onnx_encoder_backends_give_the_torch_masks_and_are_exported_once(tmp_path):
    h = at_input_size_handle(load_model("sam-tiny"), 128)
    h.load_adapter(LORA, name="lora")
    folder = encoder_folder(tmp_path, h.model_id, "lora-identity")
    enc = OnnxEncoder(h, "lora", folder)
    mtime = enc.path.stat().st_mtime_ns
    engines = ["onnxruntime"]
    try:
        import openvino  # noqa: F401

        engines.append("openvino")
    except ImportError:
        pass
    torch_pred = SamPredictor(h, adapter="lora")
    f = make_frame(seed=3)
    torch_pred.set_image(f)
    want = [torch_pred.predict(p).masks for p in (Prompt.point(45, 35), Prompt.from_box([30, 22, 66, 50]))]
    for engine in engines:
        e = enc if engine == "onnxruntime" else OnnxEncoder(h, "lora", folder, engine=engine)
        pred = SamPredictor(h, adapter="lora", encoder=e)
        pred.set_image(f)
        np.testing.assert_allclose(pred.image_embedding.numpy(), torch_pred.image_embedding.numpy(), atol=1e-3)
        for w, p in zip(want, (Prompt.point(45, 35), Prompt.from_box([30, 22, 66, 50]))):
            got = pred.predict(p).masks
            assert (got == w).mean() > 0.9999, engine
    assert enc.path.stat().st_mtime_ns == mtime  # the second backend reused the exported graph


def test_engine_config_refuses_an_unknown_backend(tmp_path):
    with pytest.raises(ValueError, match="backend"):
        EngineConfig(workspace=tmp_path, backend="tensorrt")
    assert Engine(EngineConfig(workspace=tmp_path, backend="onnxruntime")).config.backend == "onnxruntime"


@pytest.mark.slow  # one ONNX trace of sam-tiny's encoder and its dynamic-int8 quantisation (~1 min on 2 cores)
def test_onnxruntime_int8_backend_quantises_once_and_keeps_the_fp32_masks(tmp_path):
    from backend.data import open_dataset
    from backend.data.synthetic.generate import generate
    from backend.models.prompt import farthest_interior_point

    h = load_model("sam-tiny")
    folder = encoder_folder(tmp_path / "onnx", h.model_id, "base")
    fp32 = OnnxEncoder(h, None, folder)
    int8 = OnnxEncoder(h, None, folder, engine="onnxruntime-int8")
    assert int8.path.name == "encoder.int8dyn.onnx" and int8.path.stat().st_size < 0.6 * fp32.path.stat().st_size
    assert int8.cache_id and int8.cache_id != fp32.cache_id  # int8 embeddings never share fp32's cache entries
    mtime = int8.path.stat().st_mtime_ns
    assert OnnxEncoder(h, None, folder, engine="onnxruntime-int8").path.stat().st_mtime_ns == mtime  # reused
    frame = open_dataset(generate("tabletop", 3, tmp_path / "demo", seed=0))[0]
    preds = {}
    for name, enc in (("fp32", fp32), ("int8", int8)):
        preds[name] = SamPredictor(h, adapter=None, encoder=enc)
        preds[name].set_image(frame)
    diff = (preds["int8"].image_embedding - preds["fp32"].image_embedding).abs()
    assert 0 < float(diff.max()) < 0.5  # quantised (not the fp32 graph), yet close
    ids = [k for k in np.unique(frame.instances) if k != 0]
    assert ids
    for k in ids:
        prompt = Prompt.point(*farthest_interior_point(frame.instances == k))
        a, b = (preds[n].predict(prompt).best_mask for n in ("fp32", "int8"))
        assert (a & b).sum() / max((a | b).sum(), 1) >= 0.99, k


def test_engine_config_takes_the_int8_backend(tmp_path):
    assert EngineConfig(workspace=tmp_path, backend="onnxruntime-int8").backend == "onnxruntime-int8"

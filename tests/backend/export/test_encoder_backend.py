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

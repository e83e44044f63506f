"""The exported image encoder as a `SamPredictor` encoder: the studio's and the evaluation's onnxruntime / OpenVINO
backend (`SamPredictor(handle, adapter=a, encoder=OnnxEncoder(handle, a, folder))`).

The graph is the adapter-merged encoder without the depth-fusion head (the predictor applies that head as its
embedding transform, as with torch), exported once into `folder` (e.g. `<workspace>/cache/onnx/<model>-<adapter
identity>/`) and reused by later processes. fp32 graphs compute SAM's embedding to float rounding (~1e-5), so they
share the torch embeddings' cache entries; the dynamic-int8 graph (`onnxruntime-int8`) gets its own (`cache_id`).
"""

from __future__ import annotations

import hashlib
import os
import warnings
from pathlib import Path

import numpy as np
import torch

from backend.errors import ExportError
from backend.export.graphs import EncoderGraph
from backend.models.handle import LoadedModel
from backend.models.merged import merged_sam

__all__ = ["OnnxEncoder", "BACKENDS", "encoder_folder"]

BACKENDS = ("torch", "onnxruntime", "openvino", "onnxruntime-int8")
"""What computes image embeddings: torch (the model itself), or its exported encoder in onnxruntime / OpenVINO, or
its dynamic-int8 version in onnxruntime (`backend.export.quantize`; docs/results.md#cpu-backends)."""


def encoder_folder(cache_root: str | Path, model_id: str, adapter_identity: str) -> Path:
    """Where the exported encoder of (model, adapter) lives under `cache_root` (names stay short and path-safe)."""
    key = hashlib.blake2b(f"{model_id}|{adapter_identity}".encode(), digest_size=8).hexdigest()
    return Path(cache_root) / key


def export_encoder(handle: LoadedModel, adapter: str | None, path: Path) -> Path:
    """Write the adapter-merged encoder graph (pixels -> image_embeddings) to `path` (temp file, then rename)."""
    from backend.export.exporter import OPSET

    sam = merged_sam(handle, adapter)
    S = handle.image_size
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.partial-{os.getpid()}")
    try:
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")
            torch.onnx.export(EncoderGraph(sam, None).eval(), (torch.zeros(1, 3, S, S),), str(tmp), dynamo=False,
                              opset_version=OPSET, input_names=["pixels"], output_names=["image_embeddings"])
        os.replace(tmp, path)
    except Exception as e:  # noqa: BLE001 - the tracer raises many types
        tmp.unlink(missing_ok=True)
        raise ExportError(f"the image encoder of {handle.info.label} could not be exported to ONNX for the "
                          f"{adapter or 'zero-shot'} backend: {type(e).__name__}: {e}") from e
    return path


class OnnxEncoder:
    """An exported encoder graph run by onnxruntime or OpenVINO, called like `SamModel.get_image_embeddings`.

    Args:
        handle: the loaded model (the graph is exported from it on first use).
        adapter: the PEFT adapter merged into the graph (None = zero-shot); the predictor must use the same.
        folder: where the graph is kept (`encoder_folder`); reused when `encoder.onnx` is there.
        engine: `onnxruntime` or `openvino` (the fp32 graph), or `onnxruntime-int8` (its dynamic-int8 version,
            quantised once beside it; its embeddings get their own cache entries).
        threads: intra-op threads (None = the engine's default).
    """

    def __init__(self, handle: LoadedModel, adapter: str | None, folder: str | Path, *, engine: str = "onnxruntime",
                 threads: int | None = None) -> None:
        if engine not in BACKENDS[1:]:
            raise ExportError(f"OnnxEncoder engine must be one of {BACKENDS[1:]}, got {engine!r}")
        self.adapter, self.engine = adapter, engine
        path = Path(folder) / "encoder.onnx"
        if not path.exists():
            export_encoder(handle, adapter, path)
        from backend.export.runtime import _OpenVinoSession, _session

        self.cache_id = ""  # fp32: SAM's embedding to float rounding (tests/backend/export/test_encoder_backend.py)
        if engine == "onnxruntime-int8":
            from backend.export.quantize import DYNAMIC_INT8, quantize_dynamic_int8

            q = path.with_name(DYNAMIC_INT8)
            path = q if q.exists() else quantize_dynamic_int8(path, q)
            self.cache_id = "onnx-int8-dynamic"  # not fp32's embeddings: entries of its own
        self._session = _OpenVinoSession(path, threads) if engine == "openvino" else _session(path, threads)
        self.path = path

    def __call__(self, pixels: torch.Tensor) -> torch.Tensor:
        x = np.ascontiguousarray(pixels.detach().float().cpu().numpy())
        return torch.from_numpy(self._session.run(["image_embeddings"], {"pixels": x})[0])

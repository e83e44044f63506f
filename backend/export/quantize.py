"""Dynamic int8 quantisation of an exported encoder graph (`onnxruntime.quantization.quantize_dynamic`).

The MatMul / Gemm layers with weights (projections, MLPs) get per-channel int8 weights; their activations are
quantised on each call from their own range, so nothing is calibrated (ViT-B fits in memory, where static QDQ
calibration was OOM-killed at 23 GB). Attention's activation x activation products and the convolutions stay fp32.
Measured in bench/bench_backends.py (docs/results.md#cpu-backends); the `onnxruntime-int8` backend runs it.
"""

from __future__ import annotations

import os
from pathlib import Path

from backend.errors import ExportError

__all__ = ["quantize_dynamic_int8", "DYNAMIC_INT8"]

DYNAMIC_INT8 = "encoder.int8dyn.onnx"
"""The dynamic-int8 graph's file name, beside the fp32 `encoder.onnx` it is made from."""


def quantize_dynamic_int8(fp32: str | Path, out: str | Path | None = None) -> Path:
    """Write the dynamic-int8 version of the fp32 encoder graph `fp32` to `out` (default: `DYNAMIC_INT8` beside it;
    written to a temp file, then renamed) and return its path.

    Raises:
        ExportError: `fp32` is missing, or onnx / onnxruntime's quantiser are not installed or fail on it.
    """
    fp32 = Path(fp32)
    out = Path(out) if out is not None else fp32.with_name(DYNAMIC_INT8)
    if not fp32.is_file():
        raise ExportError(f"no encoder graph at {fp32} to quantise: export one first (python -m backend.export)")
    try:
        import onnx
        from onnxruntime.quantization import QuantType, quantize_dynamic
    except ImportError as e:
        raise ExportError(f"int8 quantisation needs onnx and onnxruntime ({e}): pip install -e '.[export]'") from e
    graph = onnx.load(str(fp32), load_external_data=False).graph
    weights = {i.name for i in graph.initializer}
    nodes = [n.name for n in graph.node if n.op_type in ("MatMul", "Gemm") and any(i in weights for i in n.input)]
    if not nodes:
        raise ExportError(f"{fp32} has no MatMul / Gemm layer with weights to quantise")
    tmp = out.with_name(f".{out.name}.partial-{os.getpid()}.onnx")
    try:
        quantize_dynamic(str(fp32), str(tmp), weight_type=QuantType.QInt8, per_channel=True,
                         op_types_to_quantize=["MatMul", "Gemm"], nodes_to_quantize=nodes)
        os.replace(tmp, out)
    except Exception as e:  # noqa: BLE001 - the quantiser raises many types
        tmp.unlink(missing_ok=True)
        raise ExportError(f"dynamic int8 quantisation of {fp32} failed: {type(e).__name__}: {e}") from e
    return out

"""Write an export folder: the ONNX graphs of a (fine-tuned) SAM, its pre/post-processing as data, a model card
and the torch-free runtime that runs them.

    <out>/encoder.onnx            image encoder, adapter merged [+ depth fusion]   (backend.export.graphs)
    <out>/decoder_multi.onnx      prompt encoder + mask decoder, 3 masks
    <out>/decoder_single.onnx     the same, 1 mask
    <out>/preprocess.json         input size, mean / std, resize and padding rules, depth input
    <out>/postprocess.json        low-res mask size, the upscale (bilinear, or the guided filter's parameters)
    <out>/model_card.json         weights identity, the run (config, adapter hash), its scores, the parity check
    <out>/runtime/                backend.export.runtime and the torch-free modules it imports (numpy, OpenCV, onnxruntime)

The folder is written next to `out` and renamed into place when complete, so a failed export leaves nothing.
"""

from __future__ import annotations

import json
import os
import shutil
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from backend.errors import ExportError
from backend.export.graphs import DecoderGraph, EncoderGraph
from backend.models.merged import merged_sam
from backend.models.adapter_config import PEFT_METHODS
from backend.models.methods import get_method
from backend.models.handle import LoadedModel
from backend.models.identity import file_sha16
from backend.models.loading import load_model
from backend.models.preprocess import PIXEL_MEAN, PIXEL_STD
from backend.models.run_folder import RunPaths, is_run_folder, read_run_json, read_run_model

__all__ = ["ExportResult", "export_model", "export_handle", "RUNTIME_FILES", "OPSET"]

OPSET = 17
RUNTIME_FILES = ("backend/__init__.py", "backend/errors.py", "backend/config_json.py", "backend/models/__init__.py",
                 "backend/models/guided.py", "backend/models/prediction.py", "backend/export/__init__.py", "backend/export/resample.py",
                 "backend/export/runtime.py")
"""The torch-free modules the runtime imports, copied under <out>/runtime/ with their package paths."""
_REPO = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class ExportResult:
    """What an export wrote: the folder, its model card, and the largest |ONNX - torch| seen in the check."""

    out: Path
    card: dict[str, Any]


def _run_info(run: Path) -> dict[str, Any]:
    """The run's identity and scores for the model card (config, adapter file hash, metrics)."""
    from backend.models.identity import base_identity

    paths = RunPaths(run)
    spec = read_run_model(run)
    if spec.adapter.method not in PEFT_METHODS:
        part = "its image encoder" if get_method(spec.adapter.method).adapts_encoder else "the model"
        raise ExportError(f"run {run.name}: {part} was trained with {spec.adapter.method!r}, which is not a PEFT "
                          f"adapter (those are {', '.join(PEFT_METHODS)}): the model loader cannot rebuild it and "
                          "there is no PEFT merge of it into SAM's weights, so it cannot be exported; export a PEFT "
                          "run or the base model")
    adapter_files = sorted(p for p in paths.adapter.iterdir() if p.suffix == ".safetensors")
    metrics = json.loads(paths.metrics.read_text()) if paths.metrics.exists() else None
    try:
        base = base_identity(spec.model, spec.weights, spec.image_size)
    except Exception as e:  # noqa: BLE001 - a moved base file: record what the run says instead
        base = f"{spec.model} ({spec.weights}; not found: {e})"
    return {"run": run.name, "path": str(run), "method": spec.adapter.method, "base": base,
            "adapter_sha16": {p.name: file_sha16(p) for p in adapter_files},
            "depth_head_sha16": file_sha16(paths.depth_head) if paths.depth_head.exists() else None,
            "config": read_run_json(run), "metrics": metrics}


def _export(module: torch.nn.Module, args: tuple, path: Path, names: list[str], outputs: list[str],
            dynamic: dict[str, dict[int, str]] | None = None) -> None:
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # the tracer's TracerWarnings on shape arithmetic (shapes are fixed here)
        torch.onnx.export(module, args, str(path), dynamo=False, opset_version=OPSET, input_names=names,
                          output_names=outputs, dynamic_axes=dynamic, do_constant_folding=True)


def _check(out: Path, enc: EncoderGraph, decs: dict[bool, DecoderGraph], S: int, s: int, depth: bool,
           check_encoder: bool) -> dict[str, float]:
    """Largest |ONNX - torch| of each graph on one seeded input (a 3-point prompt with a box and a mask)."""
    import onnxruntime as ort

    g = torch.Generator().manual_seed(0)
    res: dict[str, float] = {}
    px = torch.randn(1, 3, S, S, generator=g)
    dep = torch.rand(1, 1, S, S, generator=g) + 0.5
    feeds = {"pixels": px.numpy(), **({"depth": dep.numpy()} if depth else {})}
    with torch.no_grad():
        if check_encoder:
            ref = enc(px, dep if depth else None).numpy()
            got = ort.InferenceSession(str(out / "encoder.onnx"), providers=["CPUExecutionProvider"]).run(None, feeds)[0]
            res["encoder_max_abs"] = float(np.abs(got - ref).max())
            emb = torch.from_numpy(ref)
        else:
            C, grid = int(decs[True].image_pe.shape[1]), int(decs[True].image_pe.shape[-1])
            emb = torch.randn(1, C, grid, grid, generator=g)
        args = (emb, torch.tensor([[[0.3 * S, 0.4 * S], [0.6 * S, 0.5 * S], [0.1 * S, 0.2 * S], [0.7 * S, 0.8 * S]]]),
                torch.tensor([[1.0, 0.0, 2.0, 3.0]]), torch.randn(1, 1, s, s, generator=g), torch.ones(1))
        for multi, dec in decs.items():
            ref_low, ref_iou = dec(*args)
            sess = ort.InferenceSession(str(out / f"decoder_{'multi' if multi else 'single'}.onnx"),
                                        providers=["CPUExecutionProvider"])
            low, iou = sess.run(None, dict(zip(_DEC_IN, (a.numpy() for a in args))))
            res[f"decoder_{'multi' if multi else 'single'}_max_abs"] = float(max(np.abs(low - ref_low.numpy()).max(),
                                                                               np.abs(iou - ref_iou.numpy()).max()))
    return res


_DEC_IN = ["image_embeddings", "point_coords", "point_labels", "mask_input", "has_mask_input"]


def export_handle(handle: LoadedModel, out: str | Path, *, adapter: str | None = None, fusion: str | None = None,
                  run: Path | None = None, overwrite: bool = False, check_encoder: bool = True) -> ExportResult:
    """Export `handle` under `adapter` (None = zero-shot) with depth-fusion head `fusion` (None = none) to `out`.

    Args:
        handle: the loaded model (not modified; the adapter is merged into a copy).
        out: the folder to write (refused when it exists and is not empty, unless `overwrite`).
        run: the run folder it came from, for the model card.
        check_encoder: also run the encoder once through torch and onnxruntime for the card's check (about two
            embeddings' time: ~1 s for sam-tiny, ~40 s for ViT-B on 2 cores).

    Raises:
        ExportError: which part cannot be exported and why.
    """
    out = Path(out).expanduser()
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise ExportError(f"{out} exists and is not empty: choose another --out or pass --overwrite")
    if fusion is not None and fusion not in handle.fusions:
        raise ExportError(f"no depth-fusion head named {fusion!r} on {handle.info.label}")
    sam = merged_sam(handle, adapter)
    head = handle._fusions.get(fusion) if fusion else None  # noqa: SLF001 - the handle's own modules, read-only
    if head is not None and not hasattr(head, "fuse"):
        raise ExportError(f"depth-fusion head {fusion!r} has no fuse(embeddings, depth) method, so the encoder "
                          "graph cannot include it")
    S, s, C = handle.image_size, handle.low_res_size, int(sam.config.vision_config.output_channels)
    grid = handle.embedding_grid
    tmp = out.parent / f".{out.name}.partial-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    t0 = time.perf_counter()
    try:
        enc = EncoderGraph(sam, head).eval()
        enc_args = (torch.zeros(1, 3, S, S),) + ((torch.ones(1, 1, S, S),) if head is not None else ())
        enc_in = ["pixels"] + (["depth"] if head is not None else [])
        try:
            _export(enc, enc_args, tmp / "encoder.onnx", enc_in, ["image_embeddings"])
        except Exception as e:  # noqa: BLE001 - the tracer raises many types; say which graph failed
            raise ExportError(f"the image encoder{' with its depth-fusion head' if head is not None else ''} of "
                              f"{handle.info.label} could not be traced to ONNX: {type(e).__name__}: {e}") from e
        decs = {m: DecoderGraph(sam, multimask=m).eval() for m in (True, False)}
        dec_args = (torch.zeros(1, C, grid, grid), torch.zeros(1, 2, 2), torch.tensor([[1.0, -1.0]]),
                    torch.zeros(1, 1, s, s), torch.zeros(1))
        for multi, dec in decs.items():
            try:
                _export(dec, dec_args, tmp / f"decoder_{'multi' if multi else 'single'}.onnx", _DEC_IN,
                        ["low_res_logits", "iou_scores"], {"point_coords": {1: "points"}, "point_labels": {1: "points"}})
            except Exception as e:  # noqa: BLE001
                raise ExportError(f"the prompt encoder + mask decoder of {handle.info.label} could not be traced to "
                                  f"ONNX: {type(e).__name__}: {e}") from e
        check = _check(tmp, enc, decs, S, s, head is not None, check_encoder)
        refine = handle.mask_refine
        pre = {"image_size": S, "pixel_mean": list(PIXEL_MEAN), "pixel_std": list(PIXEL_STD), "channel_order": "RGB",
               "resize": "longest side to image_size, bilinear with antialias (torch / PIL triangle filter), "
                         "size rounded to nearest pixel",
               "normalise": "(pixel 0..255 - mean) / std per channel", "pad": "bottom and right with 0 after normalising",
               "layout": "float32[1, 3, S, S]",
               "depth": None if head is None else {"units": "metres, 0 = missing", "resize": "nearest-exact, longest "
                                                   "side to image_size", "pad": "bottom and right with 0 (missing)",
                                                   "layout": "float32[1, 1, S, S]"}}
        post = {"low_res_size": s, "embedding": [C, grid, grid],
                "prompt": "point_coords in model-input pixels ((x + 0.5) * resized / original - 0.5); labels 1 / 0 "
                          "points, 2 / 3 box corners, -1 padding (one when there is no box)",
                "upscale": "guided" if refine is not None else "bilinear",
                "bilinear": "logits to S x S (bilinear, half-pixel centres), crop the resized part, to the frame; "
                            "mask = logits > 0",
                "guided_filter": refine.to_dict() if refine is not None else None}
        card = {"format": "repsam-export/1", "model": handle.info.to_dict(), "model_id": handle.model_id,
                "weights_sha16": _weights_sha(handle), "adapter": adapter, "depth_fusion": fusion,
                "run": _run_info(run) if run is not None else None, "opset": OPSET,
                "parity_check": check, "export_seconds": round(time.perf_counter() - t0, 1),
                "torch": torch.__version__}
        for name, obj in (("preprocess.json", pre), ("postprocess.json", post), ("model_card.json", card)):
            (tmp / name).write_text(json.dumps(obj, indent=1, default=str) + "\n")
        for rel in RUNTIME_FILES:
            dst = tmp / "runtime" / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(_REPO / rel, dst)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if out.exists():
        shutil.rmtree(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp.rename(out)
    return ExportResult(out, card)


def _weights_sha(handle: LoadedModel) -> str | None:
    src = Path(handle.info.source)
    if src.is_file():
        return file_sha16(src)
    return None


def export_model(model: str | os.PathLike, out: str | Path, *, overwrite: bool = False, check_encoder: bool = True,
                 weights_dir: str | Path | None = None) -> ExportResult:
    """Export a model by name (`sam-tiny`, `random:sam-vit-b`, a checkpoint path) or a fine-tune run folder (its
    adapter merged, its depth-fusion head included) to `out`; see `export_handle`."""
    path = Path(str(model)).expanduser()
    run = path if is_run_folder(path) else None
    if run is not None:
        _run_info(run)  # refuses non-PEFT runs before loading anything
    handle = load_model(str(model), weights_dir=weights_dir)
    return export_handle(handle, out, adapter=handle.active_adapter, fusion=handle.active_fusion, run=run,
                         overwrite=overwrite, check_encoder=check_encoder)

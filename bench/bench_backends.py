"""Benchmark: the image embedding under torch, onnxruntime (fp32, int8) and OpenVINO, in one process and one run.

    .venv/bin/python bench/bench_backends.py [--reps 3] [--vitb-reps 1] [--no-vitb]
        # table + bench/results/bench_backends.json (docs/results.md shows it)

Models: the shipped sam-tiny (384 px) and a ViT-B-size random encoder (1024 px, real SAM ViT-B shapes). Each is
exported once (`backend.export`); backends:
- torch fp32: `SamModel.get_image_embeddings`, what the studio runs today (all cores);
- onnxruntime fp32: the exported encoder.onnx (all cores);
- onnxruntime int8 (static QDQ): per-channel int8 weights, uint8 activations, of every layer with weights
  (attention's activation products stay fp32), calibrated on demo-domain training frames
  (`onnxruntime.quantization.quantize_static`; sam-tiny only by default: calibrating ViT-B was OOM-killed at 23 GB);
- onnxruntime int8 (dynamic): per-channel int8 weights of the MatMul / Gemm layers with weights, activations
  quantised per call (`backend.export.quantize`: no calibration, so ViT-B fits in memory);
- OpenVINO (CPU plugin) on the same encoder.onnx and on each int8 graph, when `import openvino` works;
- ViT-B only: Meta's own `SamPredictor.set_image` (the `segment-anything` package, `bench/_meta_sam.py`) on the
  same weights, Meta's preprocessing included; every ViT-B row's "time vs Meta" = (its embed ms + our runtime's
  numpy preprocessing) / Meta's ms (issue #39's goal: at most 0.5), and "max |emb - Meta|" its embedding's
  difference to Meta's.
Time = median ms of `--reps` embeddings after one warm-up, the backends timed round-robin; GFLOP/s = the encoder's FLOPs (torch's FLOP counter,
counted on the meta device: no compute) / time. Mask quality: point mIoU against ground truth on demo-domain test
frames (the farthest interior point of every instance, the model's default upscale) through the torch predictor
and through the torch-free runtime with each encoder (sam-tiny only: the random ViT-B has no meaningful masks; its
row reports the embedding's max |difference| to torch instead). Rule (issue #39): a backend ships only if it is
faster than torch AND loses at most 0.005 point mIoU.
"""

from __future__ import annotations

import argparse
import gc
import json
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from bench._common import RESULTS, cpu_name, machine_info, table, write_result  # noqa: E402
from bench._meta_sam import meta_vit_b  # noqa: E402
from backend.data import open_dataset  # noqa: E402
from backend.data.synthetic.generate import generate  # noqa: E402
from backend.export.exporter import export_handle  # noqa: E402
from backend.export.quantize import quantize_dynamic_int8  # noqa: E402
from backend.export.runtime import OnnxPredictor  # noqa: E402
from backend.models.loading import load_model  # noqa: E402
from backend.models.predictor import SamPredictor  # noqa: E402
from backend.models.prompt import Prompt, farthest_interior_point  # noqa: E402
from backend.models.registry import build_model  # noqa: E402

RULE = 0.005
META = "Meta SamPredictor (segment_anything)"
DOMAINS = ("tabletop", "clutter", "transparent", "bin")
warnings.filterwarnings("ignore")


def encoder_gflop(name: str) -> float:
    """GFLOP of one image-encoder forward of registry model `name` (torch's FLOP counter on the meta device)."""
    from torch.utils.flop_counter import FlopCounterMode

    m = build_model(name, device="meta")
    S = m.config.vision_config.image_size
    with FlopCounterMode(display=False) as fc, torch.no_grad():
        m.vision_encoder(torch.empty(1, 3, S, S, device="meta"))
    return fc.get_total_flops() / 1e9


def interleaved_ms(fns: dict[str, object], reps: int) -> tuple[dict[str, float], dict[str, object]]:
    """Median ms per callable, timed round-robin (one warm-up each, then `reps` rounds of one call each) so that
    load from other processes on the machine falls on every backend alike; and each callable's last result."""
    out = {k: fn() for k, fn in fns.items()}
    ts: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(reps):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            out[k] = fn()
            ts[k].append((time.perf_counter() - t0) * 1e3)
    return {k: statistics.median(v) for k, v in ts.items()}, out


def quantize_int8(folder: Path, frames, runtime: OnnxPredictor) -> str:
    """encoder.int8.onnx in `folder`: static QDQ int8, calibrated on `frames`' preprocessed pixels."""
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    class Frames(CalibrationDataReader):
        def __init__(self) -> None:
            self.it = iter([{"pixels": runtime.preprocess(f.rgb)[0]} for f in frames])

        def get_next(self):
            return next(self.it, None)

    import onnx

    pre = folder / "encoder.pre.onnx"
    quant_pre_process(str(folder / "encoder.onnx"), str(pre), skip_symbolic_shape=True)
    graph = onnx.load(str(pre), load_external_data=False).graph
    weights = {i.name for i in graph.initializer}
    # the layers with weights (projections, MLPs, convolutions); attention's activation x activation products stay
    # fp32 (calibrating them would hold ViT-B's 12 x 4096 x 4096 attention maps per frame)
    nodes = [n.name for n in graph.node if n.op_type in ("MatMul", "Gemm", "Conv") and any(i in weights for i in n.input)]
    quantize_static(str(pre), str(folder / "encoder.int8.onnx"), Frames(), quant_format=QuantFormat.QDQ,
                    per_channel=True, weight_type=QuantType.QInt8, activation_type=QuantType.QUInt8,
                    op_types_to_quantize=["MatMul", "Conv", "Gemm"], nodes_to_quantize=nodes)
    pre.unlink()
    return "encoder.int8.onnx"


def point_miou(predict_masks, frames) -> float:
    """Mean IoU over every instance of `frames` (farthest interior point prompt, best of SAM's 3 masks)."""
    ious = []
    for f in frames:
        best = predict_masks(f)
        for k, m in best:
            gt = f.instances == k
            ious.append(float((m & gt).sum() / max((m | gt).sum(), 1)))
    return float(np.mean(ious))


def _masks_torch(pred: SamPredictor):
    def run(f):
        pred.set_image(f)
        return [(k, pred.predict(Prompt.point(*farthest_interior_point(f.instances == k))).best_mask)
                for k in np.unique(f.instances)[1:]]
    return run


def _masks_onnx(pred: OnnxPredictor):
    def run(f):
        pred.set_image(f)
        return [(k, pred.predict(points=[farthest_interior_point(f.instances == k)], labels=[1]).best_mask)
                for k in np.unique(f.instances)[1:]]
    return run


class _Lean:
    """An onnxruntime encoder session without the CPU memory arena (ViT-B: each arena keeps its peak, several GB,
    and four engines' arenas plus two torch models were OOM-killed on this 23 GB machine); time-only rows."""

    def __init__(self, path: Path) -> None:
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.enable_cpu_mem_arena = False
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        self._encoder = ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])


def _engines(folder: Path, graphs: dict[str, str], lean: bool = False) -> tuple[dict[str, OnnxPredictor], str]:
    """The exported runtimes of `graphs` (row label -> encoder file, onnxruntime and OpenVINO) and a note.
    `lean` (ViT-B): onnxruntime without its memory arena, and OpenVINO on the fp32 graph only."""
    runtimes, notes = {}, []
    for k, g in graphs.items():
        runtimes[f"onnxruntime {k}"] = _Lean(folder / g) if lean else OnnxPredictor(folder, encoder=g)
    try:
        import openvino
    except ImportError:
        return runtimes, "openvino not installed (pip install openvino)"
    for k, g in graphs.items():
        if lean and k != "fp32":
            notes.append(f"openvino on the {k} graph not run for ViT-B (memory; on sam-tiny it was slower than "
                         "openvino fp32)")
            continue
        ov_label = {"fp32": "fp32", "int8 (static QDQ)": "int8 (same QDQ graph)",
                    "int8 (dynamic)": "int8 (same dynamic graph)"}[k]
        try:
            runtimes[f"openvino {ov_label}"] = OnnxPredictor(folder, encoder=g, engine="openvino")
        except Exception as e:  # noqa: BLE001 - a graph OpenVINO cannot compile is a finding, reported in the note
            notes.append(f"openvino could not compile the {k} graph ({type(e).__name__}: {str(e)[:120]})")
    if lean:
        notes.append("onnxruntime without its memory arena")
    return runtimes, "; ".join([f"openvino {openvino.__version__}", *notes])


def bench_model(label: str, handle, frames, calib, reps: int, work: Path, quality: bool, int8: bool = True,
                meta: bool = False) -> list[dict]:
    """One model's rows: every backend's median embed ms (round-robin), GFLOP/s, embedding difference and (with
    `quality`) point mIoU. `int8`: also static QDQ (calibrated on `calib`); `meta`: also Meta's SamPredictor on the
    same weights (ViT-B only: `bench._meta_sam`), with every row's time relative to it."""
    name = "sam-vit-b" if "vit-b" in label else "sam-tiny"
    gflop = encoder_gflop(name)
    meta_pred = meta_vit_b(handle.base) if meta else None  # before the export: it loads Meta's weights into ours
    t0 = time.perf_counter()
    folder = export_handle(handle, work / name, check_encoder=False).out
    export_s = time.perf_counter() - t0
    fp32 = OnnxPredictor(folder)
    graphs = {"fp32": "encoder.onnx"}
    t0 = time.perf_counter()
    if int8:
        graphs["int8 (static QDQ)"] = quantize_int8(folder, calib, fp32)
    quant_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    graphs["int8 (dynamic)"] = quantize_dynamic_int8(folder / "encoder.onnx").name
    dyn_s = time.perf_counter() - t0
    runtimes, ov_note = _engines(folder, graphs, lean=meta)
    rgb = frames[0].rgb
    pixels_np = fp32.preprocess(rgb)[0]
    pixels = torch.from_numpy(pixels_np)
    pre_ms = statistics.median(_ms(lambda: fp32.preprocess(rgb)) for _ in range(5))
    sam = handle.base

    def torch_embed():
        with torch.no_grad():
            return sam.get_image_embeddings(pixels).numpy()

    fns = {"torch fp32": torch_embed}
    for k, rt in runtimes.items():
        fns[k] = (lambda e: (lambda: e.run(["image_embeddings"], {"pixels": pixels_np})[0]))(rt._encoder)  # noqa: SLF001
    if meta_pred is not None:
        def meta_embed():
            meta_pred.set_image(rgb)  # Meta's resize + normalise + pad + encoder
            return meta_pred.features.numpy()
        fns[META] = meta_embed
    ms, emb = interleaved_ms(fns, reps)
    ref = emb["torch fp32"]
    tq = point_miou(_masks_torch(SamPredictor(handle)), frames) if quality else None
    rows = []
    for k in fns:
        q = tq if k in ("torch fp32", META) else (point_miou(_masks_onnx(runtimes[k]), frames) if quality else None)
        own = ms[k] if k == META else ms[k] + pre_ms  # ours also pays the runtime's numpy preprocessing
        r = {"model": label, "backend": k, "embed ms": ms[k], "speed vs torch": ms["torch fp32"] / ms[k],
             "GFLOP/s": gflop / (ms[k] / 1e3), "max |emb - torch|": float(np.abs(emb[k] - ref).max()),
             "time vs Meta": own / ms[META] if meta_pred is not None else None,
             "max |emb - Meta|": float(np.abs(emb[k] - emb[META]).max()) if meta_pred is not None else None,
             "point mIoU": None if k == META else q, "d point mIoU": None if q is None or k == META else q - tq,
             "note": ""}
        r["ships"] = bool(k not in ("torch fp32", META) and ms[k] < ms["torch fp32"] and r["d point mIoU"] is not None
                          and r["d point mIoU"] >= -RULE)
        rows.append(r)
    rows[0]["note"] = (f"torch {torch.__version__}, {torch.get_num_threads()} threads; encoder {gflop:.1f} GFLOP; "
                       f"export {export_s:.0f} s; " + (f"static int8 calibration on {len(calib)} frames {quant_s:.0f} s"
                       if int8 else "no static int8 (calibrating ViT-B's graph needed more than this machine's 23 GB: "
                       "OOM-killed)") + f"; dynamic int8 quantisation {dyn_s:.0f} s; {ov_note}")
    if meta_pred is not None:
        with torch.no_grad():  # Meta's encoder on our preprocessed pixels: the weights are the same, bar float error
            same = float(np.abs(meta_pred.model.image_encoder(pixels).numpy() - ref).max())
        rows[0]["note"] += (f"; vs Meta: Meta's time is SamPredictor.set_image (its PIL resize, normalise, pad, "
                            f"encoder), ours adds the runtime's numpy preprocessing ({pre_ms:.0f} ms); Meta's encoder "
                            f"on our pixels differs from torch by at most {same:.2g} (the rest of max |emb - Meta| "
                            "is the two resizes)")
    return rows


def _ms(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return (time.perf_counter() - t0) * 1e3


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=3, help="timed embeddings per sam-tiny backend (after a warm-up)")
    ap.add_argument("--vitb-reps", type=int, default=1, help="timed embeddings per ViT-B backend (~40 s each on 2 cores)")
    ap.add_argument("--no-vitb", action="store_true", help="sam-tiny only")
    ap.add_argument("--reuse-sam-tiny", action="store_true",
                    help="keep the sam-tiny rows of the existing bench_backends.json (noted) and run ViT-B only")
    ap.add_argument("--no-meta", action="store_true", help="ViT-B without Meta's SamPredictor row")
    ap.add_argument("--vitb-int8", action="store_true",
                    help="also quantise ViT-B (its calibration held > 21 GB here and was OOM-killed)")
    ap.add_argument("--frames", type=int, default=10, help="frames rendered per demo domain (their test split scores)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        test, calib = [], []
        for d in DOMAINS:
            root = generate(d, a.frames, work / "data" / d, seed=0, width=640, height=480)
            test += [f for f in open_dataset(root, split="test")]
            calib += [open_dataset(root, split="train")[0]]
        machine = machine_info()  # its load average at the start
        if a.reuse_sam_tiny:
            old = json.loads((RESULTS / "bench_backends.json").read_text())
            rows = [r for r in old["rows"] if r["model"].startswith("sam-tiny")]
            rows[0]["note"] += (f"; sam-tiny rows from an earlier run, `{old['command']}` (load average "
                                f"{'/'.join(f'{x:.1f}' for x in old['machine']['load_avg'])} at its start), whose ViT-B "
                                "part was OOM-killed; ViT-B rerun alone")
        else:
            rows = bench_model("sam-tiny (shipped)", load_model("sam-tiny"), test, calib, a.reps, work, True)
        save(rows, machine, len(test), a)  # written after each model, so a long ViT-B part loses nothing
        if not a.no_vitb:
            gc.collect()
            rows += bench_model("ViT-B size (random:sam-vit-b)", load_model("random:sam-vit-b"), test[:1],
                                calib[:1], a.vitb_reps, work, False, int8=a.vitb_int8, meta=not a.no_meta)
            save(rows, machine, len(test), a)
    return 0


def save(rows: list[dict], machine: dict, n_test: int, a: argparse.Namespace) -> None:
    cols = ["model", "backend", "embed ms", "speed vs torch", "GFLOP/s", "max |emb - torch|", "time vs Meta",
            "max |emb - Meta|", "point mIoU", "d point mIoU", "ships", "note"]
    print(f"CPU: {cpu_name()}; {n_test} demo test frames over {', '.join(DOMAINS)}")
    print(table(rows, cols), flush=True)
    write_result("bench_backends", {"machine": machine, "cpu": cpu_name(), "rule_miou_loss": RULE,
                                    "domains": list(DOMAINS), "test_frames": n_test, "reps": a.reps,
                                    "vitb_reps": a.vitb_reps, "rows": rows})


if __name__ == "__main__":
    raise SystemExit(main())

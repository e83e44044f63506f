"""Benchmark: what makes sam-tiny's image embedding faster on this CPU, and what it costs in point mIoU.

    .venv/bin/python bench/bench_embedding.py [--frames 40] [--reps 5]   # table + bench/results/bench_embedding.json

Variants of the encoder forward pass on 640x480 frames (sam-tiny at its input size):
- threads: torch intra-op threads 1 .. all cores (the studio uses every core while no job runs);
- int8: `torch.ao.quantization.quantize_dynamic` of the encoder's nn.Linear layers;
- compile: `torch.compile` of the vision encoder (compile time reported apart);
- LoRA merged: the shipped LoRA adapter merged into the weights (`merge_and_unload`) vs PEFT's unmerged forward.
Rule (issue #25): a variant ships only where it is faster AND point mIoU on the held-out natural benchmark frames
(bench_sam_tiny's protocol, first --frames of its test seed) moves by at most 0.005. Threads and LoRA merging
do not change the arithmetic beyond float rounding (their embedding difference is reported instead).
"""

from __future__ import annotations

import argparse
import copy
import os
import statistics
import sys
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from bench._common import cpu_name, machine_info, table, write_result  # noqa: E402
from backend.data.synthetic.natural import render_natural  # noqa: E402
from backend.models.embedded import load_embedded  # noqa: E402
from backend.models.preprocess import prepare_image  # noqa: E402
from backend.training.evaluator import MODEL_DEFAULT, evaluate  # noqa: E402
from backend.training.model import AdaptedSAM  # noqa: E402

NATURAL_SEED = 424242
RULE = 0.005
warnings.filterwarnings("ignore", category=DeprecationWarning)
warnings.filterwarnings("ignore", message=".*quantiz.*")


def time_embed(sam, pixels: torch.Tensor, reps: int) -> float:
    """Median ms of one get_image_embeddings call (after one warm-up)."""
    with torch.no_grad():
        sam.get_image_embeddings(pixels)
        ts = []
        for _ in range(reps):
            t0 = time.perf_counter()
            sam.get_image_embeddings(pixels)
            ts.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(ts)


def point_miou(sam, frames) -> float:
    res = evaluate(AdaptedSAM(sam, None, method="zero-shot").eval(), {"natural": frames}, split=None,
                   refine=MODEL_DEFAULT).datasets
    return float(res["natural"]["point"]["miou"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40, help="held-out natural frames for the mIoU check")
    ap.add_argument("--reps", type=int, default=5, help="timed embeddings per variant")
    ap.add_argument("--no-compile", action="store_true", help="skip torch.compile (slow to compile on 2 cores)")
    a = ap.parse_args()
    cores = os.cpu_count() or 1
    torch.set_num_threads(cores)
    frames = [render_natural(np.random.default_rng([NATURAL_SEED, i]), width=640, height=480)
              for i in range(a.frames)]
    sam = load_embedded().eval()
    S = int(sam.config.vision_config.image_size)
    pixels = prepare_image(frames[0].rgb, S)[0][None]
    rows, out = [], {}

    base_ms = time_embed(sam, pixels, a.reps)
    base_miou = point_miou(sam, frames)
    with torch.no_grad():
        ref = sam.get_image_embeddings(pixels)
    rows.append({"variant": f"fp32, {cores} threads (baseline)", "embed ms": base_ms, "point mIoU": base_miou,
                 "d mIoU": 0.0, "ships": "yes"})
    for n in sorted({1, cores}):
        if n == cores:
            continue
        torch.set_num_threads(n)
        ms = time_embed(sam, pixels, a.reps)
        torch.set_num_threads(cores)
        rows.append({"variant": f"fp32, {n} thread(s)", "embed ms": ms, "point mIoU": base_miou, "d mIoU": 0.0,
                     "ships": "no (slower)" if ms > base_ms else "yes"})

    q = copy.deepcopy(sam)
    q.vision_encoder = torch.ao.quantization.quantize_dynamic(q.vision_encoder, {torch.nn.Linear}, dtype=torch.qint8)
    ms = time_embed(q, pixels, a.reps)
    miou = point_miou(q, frames)
    d = miou - base_miou
    with torch.no_grad():
        err = float((q.get_image_embeddings(pixels) - ref).abs().max())
    ok = ms < base_ms and abs(d) <= RULE
    rows.append({"variant": "int8 dynamic (encoder Linear)", "embed ms": ms, "point mIoU": miou, "d mIoU": d,
                 "ships": "yes" if ok else ("no (mIoU)" if abs(d) > RULE else "no (slower)")})
    out["int8_max_abs_embedding_diff"] = err
    del q

    if not a.no_compile:
        c = copy.deepcopy(sam)
        t0 = time.perf_counter()
        try:
            c.vision_encoder = torch.compile(c.vision_encoder)
            with torch.no_grad():
                c.get_image_embeddings(pixels)
            compile_s = time.perf_counter() - t0
            ms = time_embed(c, pixels, a.reps)
            miou = point_miou(c, frames)
            d = miou - base_miou
            ok = ms < base_ms and abs(d) <= RULE
            rows.append({"variant": f"torch.compile (compiled in {compile_s:.0f} s)", "embed ms": ms,
                         "point mIoU": miou, "d mIoU": d,
                         "ships": "yes" if ok else ("no (mIoU)" if abs(d) > RULE else "no (slower)")})
            out["compile_s"] = compile_s
        except Exception as e:  # noqa: BLE001 - recorded: e.g. no C compiler for inductor
            rows.append({"variant": "torch.compile", "embed ms": float("nan"), "point mIoU": float("nan"),
                         "d mIoU": float("nan"), "ships": f"no ({type(e).__name__})"})
            out["compile_error"] = f"{type(e).__name__}: {str(e)[:300]}"
        del c

    from backend.models.catalog import shipped_adapter_dirs
    from backend.models.loading import load_model
    from backend.training.run import attach_run

    lora = shipped_adapter_dirs().get("LoRA")
    if lora is not None:
        h = load_model("sam-tiny")
        attach_run(h, lora, name="lora")
        with h.using("lora") as s:
            un_ms = time_embed(s, pixels, a.reps)
            with torch.no_grad():
                un = s.get_image_embeddings(pixels)
        merged = copy.deepcopy(h.peft)
        merged.set_adapter("lora")
        merged = merged.merge_and_unload()
        m_ms = time_embed(merged, pixels, a.reps)
        with torch.no_grad():
            diff = float((merged.get_image_embeddings(pixels) - un).abs().max())
        rows.append({"variant": "LoRA adapter, PEFT unmerged", "embed ms": un_ms, "point mIoU": float("nan"),
                     "d mIoU": float("nan"), "ships": "current"})
        rows.append({"variant": "LoRA adapter, merged", "embed ms": m_ms, "point mIoU": float("nan"),
                     "d mIoU": float("nan"), "ships": "see note"})
        out["lora_merged_max_abs_embedding_diff"] = diff
        out["lora_speedup"] = un_ms / m_ms

    print(f"sam-tiny image embedding, 640x480 frames ({S} px input), {cpu_name()}, {cores} cores, "
          f"load {os.getloadavg()[0]:.2f}")
    print(table(rows, ["variant", "embed ms", "point mIoU", "d mIoU", "ships"]))
    path = write_result("bench_embedding", {
        "benchmark": "bench_embedding", "machine": machine_info(), "frames": a.frames,
        "rule": f"ship only if faster and |d point mIoU| <= {RULE}", "rows": rows, **out})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

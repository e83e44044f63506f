"""Predictor speed on this machine: embedding time, prompt-decode latency, cache-hit speed-up.

    python bench/bench_predictor.py [--quick] [--no-vit-b] [--out bench/results/bench_predictor.json]

sam-tiny uses the shipped weights when present, else random init (the JSON says which; speed does not depend on
the weight values). ViT-B is random-init (no weights can be downloaded here) and only its embedding time (the
1024 px encoder, the slow part on a CPU) plus a few decodes are measured. Frames are 640x480 synthetic natural
images. Prints a table and writes JSON with the machine, the command, the load average and the numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from backend.atomic import atomic_write_text  # noqa: E402
from bench._common import cpu_name  # noqa: E402
from backend.data.synthetic.natural import render_natural  # noqa: E402
from backend.models.cache import EmbeddingCache  # noqa: E402
from backend.models.embedded import weights_path  # noqa: E402
from backend.models.loading import load_model  # noqa: E402
from backend.models.predictor import SamPredictor  # noqa: E402
from backend.models.prompt import Prompt  # noqa: E402

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_predictor.json"


def _prompts(rng: np.random.Generator, n: int, w: int, h: int) -> list[Prompt]:
    out = []
    for i in range(n):
        if i % 3 == 2:
            x1, y1 = rng.uniform(0, w * 0.6), rng.uniform(0, h * 0.6)
            out.append(Prompt(box=[x1, y1, x1 + rng.uniform(20, w * 0.4), y1 + rng.uniform(20, h * 0.4)]))
        else:
            out.append(Prompt(points=rng.uniform([0, 0], [w - 1, h - 1], (1 + i % 2, 2)), labels=[1] + [0] * (i % 2)))
    return out


def _rel(path: str) -> str:
    try:
        return str(Path(path).resolve().relative_to(Path(__file__).resolve().parents[1]))
    except ValueError:
        return path


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


def bench_model(name: str, *, n_frames: int, n_prompts: int, allow_random: bool, seed: int = 0) -> dict:
    """Measure one model: embedding misses, cache hits, decode latency (ms)."""
    handle = load_model(name, allow_random=allow_random)
    rng = np.random.default_rng(seed)
    frames = [render_natural(rng, width=640, height=480) for _ in range(n_frames + 1)]
    pred = SamPredictor(handle, cache=EmbeddingCache(max(4, n_frames + 2)))
    pred.set_image(frames[-1])  # warm-up (allocator, kernels); not timed
    pred.predict(Prompt.point(320, 240))
    embed = []
    for f in frames[:-1]:
        t0 = time.perf_counter()
        info = pred.set_image(f)
        embed.append(_ms(t0))
        assert not info["cache_hit"]
    hits = []
    for f in frames[:-1]:
        t0 = time.perf_counter()
        info = pred.set_image(f)
        hits.append(_ms(t0))
        assert info["cache_hit"]
    decode = []
    for p in _prompts(rng, n_prompts, 640, 480):
        t0 = time.perf_counter()
        pred.predict(p)
        decode.append(_ms(t0))
    pct = lambda xs, q: float(np.percentile(xs, q))
    return {
        "model": name,
        "label": handle.info.label,
        "weights": handle.info.kind + ("" if handle.info.kind == "random" else f" ({_rel(handle.info.source)})"),
        "input_px": handle.image_size,
        "frame": "640x480",
        "embed_ms": {"mean": float(np.mean(embed)), "min": float(np.min(embed)), "runs": len(embed)},
        "cache_hit_ms": {"mean": float(np.mean(hits)), "runs": len(hits)},
        "cache_speedup": float(np.mean(embed) / max(np.mean(hits), 1e-6)),
        "decode_ms": {"p50": pct(decode, 50), "p95": pct(decode, 95), "max": float(np.max(decode)), "runs": len(decode),
                      "multimask": True, "includes": "prompt encode + mask decode + upscale to 640x480"
                      + (" (sam-tiny: the guided-filter refinement)" if handle.mask_refine is not None else "")},
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer runs (use when the machine is busy)")
    ap.add_argument("--no-vit-b", action="store_true", help="skip the slow ViT-B embedding")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's own)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
        cv2.setNumThreads(args.threads)  # sam-tiny's mask refinement runs in OpenCV
    load_before = os.getloadavg()
    tiny_weights = weights_path("sam-tiny").exists()
    rows = [bench_model("sam-tiny", n_frames=3 if args.quick else 10, n_prompts=60 if args.quick else 300,
                        allow_random=True)]
    if not args.no_vit_b:
        rows.append(bench_model("random:sam-vit-b", n_frames=1 if args.quick else 2, n_prompts=20 if args.quick else 50,
                                allow_random=True))
    result = {
        "benchmark": "bench_predictor",
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "machine": {"cpu": cpu_name(), "cores": os.cpu_count(), "torch_threads": torch.get_num_threads(),
                    "opencv_threads": cv2.getNumThreads(),
                    "torch": torch.__version__, "python": platform.python_version(), "platform": platform.platform()},
        "load_average": {"before": [round(x, 2) for x in load_before],
                         "after": [round(x, 2) for x in os.getloadavg()]},
        "note": " ".join([
            "sam-tiny " + ("with the shipped weights." if tiny_weights else "random-init (no shipped weights yet)."),
            "" if args.no_vit_b else "ViT-B random-init (speed does not depend on weight values).",
            "Quick run (--quick)." if args.quick else "",
            "Machine shared with other jobs (see load_average): numbers are upper bounds.",
        ]).replace("  ", " "),
        "target": {"decode_p95_ms": 30.0},
        "results": rows,
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    print(f"{'model':40s} {'embed ms':>10s} {'hit ms':>8s} {'speedup':>9s} {'decode p50':>11s} {'p95':>7s}")
    for r in rows:
        print(f"{r['label']:40s} {r['embed_ms']['mean']:10.1f} {r['cache_hit_ms']['mean']:8.3f} "
              f"{r['cache_speedup']:8.0f}x {r['decode_ms']['p50']:11.1f} {r['decode_ms']['p95']:7.1f}")
    print(f"load average before/after: {result['load_average']}; wrote {args.out}")
    atomic_write_text(args.out, json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()

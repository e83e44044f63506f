"""Benchmark: what a smaller model input buys (training speed) and costs (zero-shot point mIoU) for sam-tiny.

    .venv/bin/python bench/bench_input_size.py [--sizes 384,256] [--reps 5] [--frames 24]
    # table + bench/results/bench_input_size.json

Per input side (the shipped weights run there with their position embeddings interpolated, `at_input_size`):
- train step: one LoRA r 8 training step of the fine-tuning code (`training_loss` + backward + AdamW step) on one
  toy frame with 8 prompts, median over --reps after a warm-up; the sizes are interleaved in one process, so the
  ratio holds on a loaded machine even where the absolute seconds do not;
- zero-shot point / box mIoU on the held-out natural benchmark frames (bench_sam_tiny's test seed, 640x480).
The study (`SUITES["study"]`) runs at 256 px for this speed; its tables say so and measure zero-shot there too.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from bench._common import cpu_name, machine_info, table, write_result  # noqa: E402
from backend.data.synthetic.natural import render_natural  # noqa: E402
from backend.training.config import AdapterConfig, FinetuneConfig, LossConfig, PromptConfig  # noqa: E402
from backend.training.data import load_frames, make_batch, prepare_frame  # noqa: E402
from backend.training.evaluator import MODEL_DEFAULT, evaluate  # noqa: E402
from backend.training.model import AdaptedSAM, build_adapted, build_base  # noqa: E402
from backend.training.trainer import training_loss  # noqa: E402

NATURAL_SEED = 424242  # bench_sam_tiny's held-out test seed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="384,256")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--frames", type=int, default=24, help="natural frames scored per size")
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    sizes = [int(s) for s in a.sizes.split(",")]
    toy = list(load_frames("toy:2", split="train"))
    steps = {}
    for px in sizes:
        cfg = FinetuneConfig(image_size=px, adapter=AdapterConfig(method="lora", rank=8),
                             loss=LossConfig(edge_weight=0.0), prompts=PromptConfig(prompts_per_image=8))
        model = build_adapted(cfg, total_steps=10)
        frames = [prepare_frame(f, model.image_size) for f in toy]
        opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4)
        steps[px] = (model, frames, opt, cfg)
    times: dict[int, list[float]] = {px: [] for px in sizes}
    for rep in range(a.reps + 1):  # the first round warms up
        for px in sizes:
            model, frames, opt, cfg = steps[px]
            rng = np.random.default_rng(rep)
            t0 = time.perf_counter()
            loss, _ = training_loss(model, make_batch(frames[:1], cfg.prompts, rng), cfg, rng)
            opt.zero_grad()
            loss.backward()
            opt.step()
            if rep:
                times[px].append(time.perf_counter() - t0)
    natural = [render_natural(np.random.default_rng([NATURAL_SEED, i]), width=640, height=480)
               for i in range(a.frames)]
    rows = []
    ref = sizes[0]
    for px in sizes:
        sam = build_base("sam-tiny", "embedded", image_size=px)
        ev = evaluate(AdaptedSAM(sam, None, method="zero-shot").eval(), {"natural": natural}, split=None,
                      refine=MODEL_DEFAULT).datasets["natural"]
        rows.append({"input px": px, "train step s (median)": statistics.median(times[px]),
                     f"speed-up vs {ref} px": statistics.median(times[ref]) / statistics.median(times[px]),
                     "zero-shot point mIoU": float(ev["point"]["miou"]), "zero-shot box mIoU": float(ev["box"]["miou"])})
    cols = list(rows[0])
    print(f"CPU: {cpu_name()}, {a.threads} thread(s)")
    print(table(rows, cols))
    write_result("bench_input_size", {"machine": machine_info(torch_threads=a.threads),
                                      "settings": {"sizes": sizes, "reps": a.reps, "frames": a.frames,
                                                   "step": "LoRA r 8, 1 toy frame x 8 prompts, AdamW"},
                                      "rows": rows})


if __name__ == "__main__":
    main()

"""Benchmark of a fine-tuning step: time and peak memory of LoRA, RepSAM and full fine-tuning at the same batch
(ratios to LoRA in one run), and the exact trainable parameter count of every method.

    .venv/bin/python bench/bench_train.py            # prints a table, writes bench/results/bench_train.json
    .venv/bin/python bench/bench_train.py --steps 5 --batch-images 2 --prompts 8

Random-init sam-tiny, toy RGB-D frames, the real training step (encoder + decoder forward, dice + BCE + edge
loss, backward, AdamW), no corrective round (so every step does the same work). Time: the methods' steps are
taken round-robin in one process (a shared machine's load hits all alike), warm-up steps untimed, median step
time. Memory: each method alone in a fresh subprocess, so the peak is its own. Peak memory: CUDA
max_memory_allocated on a GPU; on a CPU the process's peak resident set (ru_maxrss) and its growth over the
resident set just before the first step. RepSAM uses the regime plan 16/8/4 over the 12 blocks (4/4/4).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

OUT = ROOT / "bench" / "results" / "bench_train.json"
REPSAM_RANKS = {b: (16 if b < 4 else 8 if b < 8 else 4) for b in range(12)}
TIMED = ("lora", "repsam", "full")


def _cfg(method: str, args):
    from backend.training.config import AdapterConfig, FinetuneConfig, PromptConfig

    ad = AdapterConfig(method=method, ranks=REPSAM_RANKS if method == "repsam" else None)
    return FinetuneConfig(weights="random", dataset="toy", batch_images=args.batch_images, steps=args.steps,
                          prompts=PromptConfig(prompts_per_image=args.prompts, correction_prob=0.0), adapter=ad)


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


class _Trainer:
    """One method's model, optimizer and fixed frames; `step(i)` runs training step i and returns its seconds."""

    def __init__(self, method: str, args) -> None:
        import torch

        from backend.training.data import prepare_frame, toy_frames
        from backend.training.model import build_adapted

        self.dev = torch.device(args.device)
        self.cfg = _cfg(method, args)
        self.model = build_adapted(self.cfg, total_steps=args.steps).to(self.dev).train()
        self.frames = [prepare_frame(f, self.model.image_size) for f in toy_frames("train", args.batch_images)]
        self.opt = torch.optim.AdamW([p for p in self.model.parameters() if p.requires_grad], lr=1e-4,
                                     weight_decay=0.01)

    def step(self, i: int) -> float:
        import numpy as np
        import torch

        from backend.training.data import make_batch
        from backend.training.trainer import training_loss

        rng = np.random.default_rng([0, i])
        batch = {k: v.to(self.dev) for k, v in make_batch(self.frames, self.cfg.prompts, rng).items()}
        cuda = self.dev.type == "cuda"
        if cuda:
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        with torch.autocast("cuda", dtype=torch.bfloat16, enabled=cuda):
            loss, _ = training_loss(self.model, batch, self.cfg, rng)
        loss.backward()
        self.opt.step()
        self.opt.zero_grad(set_to_none=True)
        if cuda:
            torch.cuda.synchronize()
        return time.perf_counter() - t0


def interleaved_times(args) -> dict[str, list[float]]:
    """Step times of every timed method, steps taken round-robin in one process so that load on a shared
    machine hits all methods alike."""
    import torch

    torch.set_num_threads(args.threads)
    trainers = {m: _Trainer(m, args) for m in TIMED}
    times: dict[str, list[float]] = {m: [] for m in TIMED}
    for i in range(args.warmup + args.steps):
        for m, t in trainers.items():
            dt = t.step(i)
            if i >= args.warmup:
                times[m].append(dt)
    return times


def child(method: str, args) -> dict:
    """Peak memory of `args.warmup + args.steps` training steps of `method`, alone in this process."""
    import torch

    torch.set_num_threads(args.threads)
    t = _Trainer(method, args)
    dev = t.dev
    rss0 = _rss_mb()
    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    for i in range(args.warmup + args.steps):
        t.step(i)
    model = t.model
    out = {"method": method, "trainable": model.trainable()}
    if dev.type == "cuda":
        out["peak_mem_mb"] = torch.cuda.max_memory_allocated() / 2**20
    else:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        out["peak_rss_mb"] = peak
        out["peak_mem_mb"] = peak - rss0  # growth over the pre-training resident set
    return out


def param_counts() -> dict[str, dict[str, int]]:
    """Exact trainable parameters of every method on sam-tiny (RepSAM: the benchmark's plan; depth head apart)."""
    from backend.models.adapters import apply_method, trainable_breakdown
    from backend.models.depth_fusion import DepthFusion
    from backend.models.adapters import trainable_count
    from backend.models.registry import build_model
    from backend.training.config import AdapterConfig, DepthConfig

    out = {}
    for m in ("zero-shot", "full", "lora", "repsam", "dora", "adalora", "vera", "bottleneck-adapter"):
        cfg = AdapterConfig(method=m, ranks=REPSAM_RANKS if m == "repsam" else None)
        out[m] = trainable_breakdown(apply_method(build_model("sam-tiny"), cfg, total_steps=10, seed=0))
    d = DepthConfig()
    out["depth-head"] = {"total": trainable_count(DepthFusion(128, width=d.width, gate_hidden=d.gate_hidden))}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=8, help="timed steps per method")
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--batch-images", type=int, default=2)
    ap.add_argument("--prompts", type=int, default=8, help="prompts per image")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.child, args)))
        return
    import torch

    rows = {}
    for m in TIMED:
        cmd = [sys.executable, __file__, "--child", m] + [f"--{k.replace('_', '-')}={getattr(args, k)}" for k in
                                                          ("steps", "warmup", "batch_images", "prompts", "threads",
                                                           "device")]
        res = subprocess.run(cmd, capture_output=True, text=True, check=True, cwd=ROOT)
        rows[m] = json.loads(res.stdout.strip().splitlines()[-1])
    for m, ts in interleaved_times(args).items():
        rows[m]["step_ms_median"] = 1000 * statistics.median(ts)
        rows[m]["step_ms_all"] = [round(1000 * t, 2) for t in ts]
    for m in TIMED:
        rows[m]["time_vs_lora"] = rows[m]["step_ms_median"] / rows["lora"]["step_ms_median"]
        rows[m]["mem_vs_lora"] = rows[m]["peak_mem_mb"] / rows["lora"]["peak_mem_mb"]
    counts = param_counts()
    print(f"sam-tiny (random init), batch {args.batch_images} images x {args.prompts} prompts, {args.device}, "
          f"{args.threads} thread(s)")
    print(f"{'method':<10} {'step ms':>9} {'x LoRA':>7} {'peak MB':>9} {'x LoRA':>7} {'trainable':>11} {'encoder':>9}")
    for m in TIMED:
        r = rows[m]
        print(f"{m:<10} {r['step_ms_median']:>9.1f} {r['time_vs_lora']:>7.2f} {r['peak_mem_mb']:>9.1f} "
              f"{r['mem_vs_lora']:>7.2f} {r['trainable']['total']:>11,} {r['trainable']['encoder']:>9,}")
    print("\ntrainable parameters per method (encoder / decoder / total):")
    for m, c in counts.items():
        print(f"  {m:<12} {c.get('encoder', 0):>10,} {c.get('decoder', 0):>10,} {c['total']:>10,}")
    result = {
        "benchmark": "bench_train",
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "machine": {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
                    "cpu_count": os.cpu_count(), "python": platform.python_version(), "torch": torch.__version__,
                    "device": args.device, "threads": args.threads,
                    "note": "2 shared CPU cores; sam-tiny pretraining ran in the background during the measurement"},
        "setup": {"model": "sam-tiny (random init)", "batch_images": args.batch_images, "prompts_per_image":
                  args.prompts, "timed_steps": args.steps, "warmup_steps": args.warmup, "repsam_ranks": REPSAM_RANKS,
                  "memory": "CUDA max_memory_allocated, or on CPU peak RSS growth over the pre-training RSS"},
        "timed": rows,
        "trainable_params": counts,
    }
    if not args.no_write:
        OUT.parent.mkdir(parents=True, exist_ok=True)
        tmp = OUT.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(result, indent=1))
        tmp.replace(OUT)
        print(f"\nwrote {OUT.relative_to(ROOT)}")


if __name__ == "__main__":
    main()

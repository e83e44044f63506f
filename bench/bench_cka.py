"""Benchmark of the layer-wise domain CKA: cost relative to a plain encoder forward pass, and memory vs image count.

    .venv/bin/python bench/bench_cka.py            # prints a table, writes bench/results/bench_cka.json

- time: the calibrated analysis (same-domain floor, valid tokens, every block hooked, float64 moments) of the
  SHIPPED sam-tiny at its real input size over 640x480 synthetic natural frames (2N/3 source: two disjoint parts
  for the floor, N/3 target) vs a plain forward pass of the same encoder over the same N images with the same
  preprocessing (median of interleaved repeats, so background load hits every case alike);
- memory: peak resident-set growth over the post-warm-up baseline (sampled every 2 ms; also the maxrss delta), one
  fresh subprocess per point, for N = 8, 16, 32 random 96x128 images through a random-init sam-tiny, streamed vs
  the naive approach that keeps every block's tokens and forms n_tokens x n_tokens Gram matrices.
One thread.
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
import threading
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from backend.analysis.cka import center_gram  # noqa: E402
from backend.analysis.layer_shift import domain_layer_similarity, AnalysisConfig  # noqa: E402
from backend.models.preprocess import prepare_image  # noqa: E402
from backend.models.loading import load_model  # noqa: E402
from backend.models.registry import build_model  # noqa: E402
from backend.models.identity import base_identity  # noqa: E402
from bench._common import cpu_name  # noqa: E402

OUT = ROOT / "bench" / "results" / "bench_cka.json"


class Frame:
    def __init__(self, rgb):
        self.rgb = rgb


def images(n: int, seed: int) -> list[Frame]:
    rng = np.random.default_rng(seed)
    return [Frame(rng.integers(0, 256, size=(96, 128, 3), dtype=np.uint8)) for _ in range(n)]


def natural_frames(n: int, seed: int) -> list:
    """n synthetic natural frames at 640x480 (the renderer of the source domain)."""
    from backend.data.synthetic.natural import render_natural

    rng = np.random.default_rng(seed)
    return [render_natural(rng, width=640, height=480) for _ in range(n)]


def _encoder(model):
    from backend.analysis.layer_shift import find_vision_encoder

    return find_vision_encoder(model)


def plain_forward(model, frames, batch: int) -> None:
    enc = _encoder(model)
    size = enc.config.image_size
    with torch.no_grad():
        for i in range(0, len(frames), batch):
            enc(torch.stack([prepare_image(f.rgb, size)[0] for f in frames[i:i + batch]]))


def streamed(model, src, tgt, *, seeds: int, tokens: int | None, batch: int, floor: bool = False,
             valid: str = "all"):
    n = len(tgt) if floor else len(src)
    cfg = AnalysisConfig(n_images=n, seeds=(42, 123, 456, 789, 1024)[:seeds], tokens_per_image=tokens,
                         batch_size=batch, floor=floor, tokens=valid)
    return domain_layer_similarity(model, src, tgt, config=cfg)


def naive(model, src, tgt, *, tokens: int | None, batch: int) -> np.ndarray:
    """Keep every block's tokens of both sets; rho from centred token Gram matrices (Gram form of domain CKA)."""
    enc = model.vision_encoder
    keep: dict[str, dict[int, list[torch.Tensor]]] = {"s": {}, "t": {}}
    side = {"v": "s"}
    rng = np.random.default_rng(0)

    def hook(i):
        def f(m, a, o):
            tok = o.reshape(o.shape[0], -1, o.shape[-1])
            if tokens is not None:
                idx = torch.from_numpy(rng.choice(tok.shape[1], size=tokens, replace=False))
                tok = tok[:, idx]
            keep[side["v"]].setdefault(i, []).append(tok.reshape(-1, tok.shape[-1]).double())
        return f

    hs = [b.register_forward_hook(hook(i)) for i, b in enumerate(enc.layers)]
    try:
        for name, frames in (("s", src), ("t", tgt)):
            side["v"] = name
            plain_forward(model, frames, batch)
    finally:
        for h in hs:
            h.remove()
    rho = []
    for i in range(len(enc.layers)):
        xs, xt = torch.cat(keep["s"][i]), torch.cat(keep["t"][i])
        xs, xt = xs - xs.mean(0), xt - xt.mean(0)
        kss, ktt, kst = xs @ xs.T, xt @ xt.T, xs @ xt.T  # n x n Gram matrices: memory grows as n²
        rho.append(float((kst * kst).sum() / (torch.linalg.norm(center_gram(kss)) * torch.linalg.norm(
            center_gram(ktt)))))
    return np.array(rho)


def rss_mb() -> float:
    """Current resident set size of this process (Linux /proc)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


class PeakRSS:
    """Samples the resident set size every 2 ms in a thread (torch releases the GIL) and keeps the peak."""

    def __enter__(self):
        self.base, self.peak, self._stop = rss_mb(), rss_mb(), threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()
        return self

    def _run(self):
        while not self._stop.wait(0.002):
            self.peak = max(self.peak, rss_mb())

    def __exit__(self, *exc):
        self._stop.set()
        self._t.join()
        self.peak = max(self.peak, rss_mb())


def memory_point(method: str, n: int, tokens: int | None, batch: int) -> dict:
    """Run in a fresh process: peak RSS growth of one analysis over n images, beyond model + warm-up."""
    torch.set_num_threads(1)
    model = build_model("sam-tiny")
    src, tgt = images(n // 2, 1), images(n // 2, 2)
    plain_forward(model, images(batch, 3), batch)  # warm-up: allocator pools, lazy init
    base_max = maxrss_mb()
    t0 = time.perf_counter()
    with PeakRSS() as mem:
        if method == "streamed":
            streamed(model, src, tgt, seeds=5, tokens=tokens, batch=batch)
        else:
            naive(model, src, tgt, tokens=tokens, batch=batch)
    return {"method": method, "n_images": n, "peak_rss_growth_mb": round(mem.peak - mem.base, 2),
            "maxrss_growth_mb": round(maxrss_mb() - base_max, 2), "seconds": round(time.perf_counter() - t0, 3)}


def maxrss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=24, help="images for the timing run (2/3 source, 1/3 target)")
    ap.add_argument("--tokens", type=int, default=64, help="tokens per image and block")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--mem-batch", type=int, default=4, help="batch of the memory points (N=8 fills whole batches)")
    ap.add_argument("--memory-point", nargs=2, metavar=("METHOD", "N"), help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--timing-only", action="store_true",
                    help="skip the naive-vs-streamed agreement and the memory points (the naive Gram form at the "
                         "384 px input needs tens of GB)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.memory_point:
        print(json.dumps(memory_point(args.memory_point[0], int(args.memory_point[1]), args.tokens, args.batch)))
        return

    # timing: the shipped weights at their real input size, realistic frames, the calibrated default analysis
    shipped = load_model("sam-tiny")
    third = max(2, args.n // 3)
    src, tgt = natural_frames(2 * third, 1), natural_frames(third, 2)
    both = src + tgt
    plain_forward(shipped, both[: args.batch], args.batch)  # warm-up
    rows = {}
    cases = {"calibrated (floor, valid tokens), 1 seed": dict(seeds=1, tokens=None, floor=True, valid="valid"),
             "calibrated (floor, valid tokens), 5 seeds": dict(seeds=5, tokens=None, floor=True, valid="valid"),
             f"calibrated, 5 seeds, {args.tokens} tok": dict(seeds=5, tokens=args.tokens, floor=True, valid="valid"),
             "uncalibrated (no floor, all tokens), 5 seeds": dict(seeds=5, tokens=None)}
    times: dict[str, list[float]] = {"plain forward": [], **{k: [] for k in cases}}
    for _ in range(args.repeats):  # interleaved, so background load hits every case alike
        t = time.perf_counter()
        plain_forward(shipped, both, args.batch)
        times["plain forward"].append(time.perf_counter() - t)
        for name, kw in cases.items():
            t = time.perf_counter()
            rep = streamed(shipped, src, tgt if kw.get("floor") else src[:third] + tgt, batch=args.batch, **kw) \
                if kw.get("floor") else streamed(shipped, src[:len(both) // 2], both[len(both) // 2:],
                                                 batch=args.batch, **kw)
            times[name].append(time.perf_counter() - t)
            rows[name] = rep
    plain = statistics.median(times["plain forward"])
    timing = {k: {"median_s": round(statistics.median(v), 4), "runs_s": [round(x, 4) for x in v],
                  "ratio_to_plain": round(statistics.median(v) / plain, 3)} for k, v in times.items()}
    agree, memory = None, []
    if not args.timing_only:
        # the naive Gram form and the streamed moments compute the same rho (random model, all tokens kept)
        model = build_model("sam-tiny")
        rs, rt = images(8, 1), images(8, 2)
        full = naive(model, rs, rt, tokens=None, batch=args.batch)
        agree = float(np.abs(full - streamed(model, rs, rt, seeds=1, tokens=None, batch=args.batch).values).max())
    for method in ("streamed", "naive") if not args.timing_only else ():
        for n in (8, 16, 32):
            res = subprocess.run([sys.executable, __file__, "--memory-point", method, str(n), "--tokens",
                                  str(args.tokens), "--batch", str(args.mem_batch)], capture_output=True, text=True,
                                 check=True, cwd=ROOT)
            memory.append(json.loads(res.stdout.strip().splitlines()[-1]))

    print(f"shipped sam-tiny at {_encoder(shipped).config.image_size} px, {len(both)} images at 640x480 "
          f"({2 * third} source + {third} target), batch {args.batch}, 1 thread, median of {args.repeats}")
    print(f"{'case':46} {'seconds':>9} {'x plain':>8}")
    for k, v in timing.items():
        print(f"{k:46} {v['median_s']:>9.3f} {v['ratio_to_plain']:>8.3f}")
    if agree is not None:
        print(f"max |rho_naive - rho_streamed| (all tokens): {agree:.2e}")
    print(f"{'memory':10} {'N':>4} {'peak RSS growth MB':>19} {'maxrss growth MB':>17} {'seconds':>8}")
    for m in memory:
        print(f"{m['method']:10} {m['n_images']:>4} {m['peak_rss_growth_mb']:>19.1f} {m['maxrss_growth_mb']:>17.1f} "
              f"{m['seconds']:>8.2f}")

    result = {"machine": {"platform": platform.platform(), "cpu": cpu_name(), "cpus": os.cpu_count(),
                          "torch": torch.__version__, "threads": torch.get_num_threads(),
                          "load_avg_at_start": os.getloadavg()},
              "command": " ".join([Path(sys.executable).name, *sys.argv]),
              "model": base_identity("sam-tiny", "embedded"),
              "timing_images": len(both), "frame_size": [480, 640], "tokens_per_image": args.tokens,
              "batch": args.batch, "timing": timing, "naive_vs_streamed_max_abs_diff": agree,
              "memory_model": "random:sam-tiny", "memory": memory, "memory_batch": args.mem_batch,
              "measure": rows["calibrated (floor, valid tokens), 5 seeds"].definition,
              "floor_test": rows["calibrated (floor, valid tokens), 5 seeds"].floor_test}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=1))
    os.replace(tmp, args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

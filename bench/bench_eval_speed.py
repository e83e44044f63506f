"""Benchmark: evaluation time per frame with the metrics on each mask's bounding box vs on the whole frame.

    .venv/bin/python bench/bench_eval_speed.py [--dataset datasets/study/textureless] [--frames 12] [--reps 3]
    # table + bench/results/bench_eval_speed.json

`boundary_f1` and `farthest_interior_point` compute on the bounding box of the masks (exactly the full-frame
values; tests/backend/training/test_seg_metrics.py compares them). This scores the same test frames with the
shipped sam-tiny at the study's 256 px input through `evaluate`, once with those and once with the full-frame
definitions patched in, alternating in one process (the ratio holds on a loaded machine; the seconds do not), and
checks both give the same scores. Without the dataset it renders a small textureless domain into a temp folder.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402
from scipy import ndimage  # noqa: E402

from bench._common import cpu_name, machine_info, table, write_result  # noqa: E402
import backend.models.prompt as prompt_mod  # noqa: E402
import backend.training.metrics as metrics_mod  # noqa: E402
import backend.training.prompts as prompts_mod  # noqa: E402
from backend.training.config import AdapterConfig, FinetuneConfig  # noqa: E402
from backend.training.data import load_frames  # noqa: E402
from backend.training.evaluator import evaluate  # noqa: E402
from backend.training.model import build_adapted  # noqa: E402


def _full_bf1(pred, gt, *, tol_px=2.0):
    pred, gt = np.asarray(pred, bool), np.asarray(gt, bool)
    bp, bg = metrics_mod.mask_boundary(pred), metrics_mod.mask_boundary(gt)
    n_p, n_g = int(bp.sum()), int(bg.sum())
    if n_p == 0 and n_g == 0:
        return 1.0, 1.0, 1.0
    if n_p == 0 or n_g == 0:
        return 0.0, float(n_p == 0), float(n_g == 0)
    p = float((ndimage.distance_transform_edt(~bg)[bp] <= tol_px).mean())
    r = float((ndimage.distance_transform_edt(~bp)[bg] <= tol_px).mean())
    return (0.0 if p + r == 0 else 2 * p * r / (p + r)), p, r


def _full_point(mask):
    dt = ndimage.distance_transform_edt(np.pad(np.asarray(mask, bool), 1))[1:-1, 1:-1]
    y, x = np.unravel_index(int(np.argmax(dt)), dt.shape)
    return np.array([x, y], np.float64)


@contextmanager
def full_frame():
    """The full-frame definitions in place of the bounding-box ones, wherever evaluate reaches them."""
    import backend.training.evaluator as ev_mod

    saved = [(ev_mod, "boundary_f1", ev_mod.boundary_f1), (prompt_mod, "farthest_interior_point",
             prompt_mod.farthest_interior_point)]
    if hasattr(prompts_mod, "farthest_interior_point"):
        saved.append((prompts_mod, "farthest_interior_point", prompts_mod.farthest_interior_point))
    try:
        ev_mod.boundary_f1 = _full_bf1
        for mod, name, _ in saved[1:]:
            setattr(mod, name, _full_point)
        yield
    finally:
        for mod, name, fn in saved:
            setattr(mod, name, fn)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", type=Path, default=ROOT / "datasets" / "study" / "textureless")
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    tmp = None
    data = a.dataset
    if not (data / "metadata.json").exists():
        from backend.data.synthetic.generate import generate

        tmp = tempfile.TemporaryDirectory()
        data = Path(tmp.name) / "textureless"
        generate("textureless", 40, data, seed=11)
    frames = list(load_frames(str(data), split="test", max_frames=a.frames))
    cfg = FinetuneConfig(dataset=str(data), image_size=256, adapter=AdapterConfig(method="zero-shot"))
    model = build_adapted(cfg, total_steps=0).eval()
    evaluate(model, frames[:1], name="warm-up")
    times: dict[str, list[float]] = {"bounding box": [], "full frame": []}
    scores: dict[str, dict] = {}
    for _ in range(a.reps):
        for mode in times:
            t0 = time.perf_counter()
            if mode == "full frame":
                with full_frame():
                    ev = evaluate(model, frames, name="d")
            else:
                ev = evaluate(model, frames, name="d")
            times[mode].append((time.perf_counter() - t0) / len(frames))
            scores[mode] = {k: v for k, v in ev.to_dict()["overall"].items() if k != "latency_ms"}
    same = scores["bounding box"] == scores["full frame"]
    full = statistics.median(times["full frame"])
    rows = [{"metrics on": mode, "s per frame (median)": statistics.median(t),
             "speed-up": full / statistics.median(t)} for mode, t in times.items()]
    print(f"CPU: {cpu_name()}, {a.threads} thread(s); {len(frames)} test frames of {data.name} at 256 px; "
          f"identical scores: {same}")
    print(table(rows, list(rows[0])))
    write_result("bench_eval_speed", {"machine": machine_info(torch_threads=a.threads),
                                      "settings": {"dataset": data.name, "frames": len(frames), "reps": a.reps,
                                                   "image_size": 256, "model": "sam-tiny (shipped)"},
                                      "identical_scores": same, "rows": rows})
    if tmp is not None:
        tmp.cleanup()
    if not same:
        raise SystemExit("the bounding-box metrics gave other scores than the full-frame ones")


if __name__ == "__main__":
    main()

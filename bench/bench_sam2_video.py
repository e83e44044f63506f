"""SAM 2's video memory side by side with Meta's own: `Sam2MemoryPropagator` (transformers' Sam2VideoModel, weights
converted from Meta's .pt) vs Meta's `SAM2VideoPredictor` (the `sam2` package), same random weights, same clip and
masks on frame 0, one process.

    PYTHONPATH=. python bench/bench_sam2_video.py [--sizes sam2-toy] [--frames 8] [--objects 2] [--reps 3]

Prints a table and writes bench/results/bench_sam2_video.json: per size, the median ms per tracked frame of a
forward propagation from the masks on frame 0 (ours: `propagate`, which also conditions on frame 0 and preprocesses
each frame; Meta: `add_new_mask` + `propagate_in_video` on frames it loaded and preprocessed beforehand in
`init_state`), the ratio Meta / ours (> 1 = ours faster), and the smallest per-frame mask IoU between the two.
The clip is the YCB-Video-layout fixture video of the tests (tests/fixtures/sequences.py). Random weights (no SAM 2
weights can be downloaded here; speed does not depend on the values), with the object-score head set to `present`
as in the parity test (tests/backend/sequences/test_sam2_memory.py).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench._common import machine_info, table, write_result  # noqa: E402
from backend.data import open_dataset  # noqa: E402
from backend.models.loading import load_model  # noqa: E402
from backend.models.preprocess import prepare_image  # noqa: E402
from backend.models.sam2_video import memory_model  # noqa: E402
from backend.sequences import PropagationConfig, Track, dataset_sequences  # noqa: E402
from backend.sequences.memory import Sam2MemoryPropagator  # noqa: E402
from backend.training.metrics import iou  # noqa: E402
from tests.backend.models.sam2_builders import TOY_OVERRIDES, build_meta_sam2  # noqa: E402
from tests.fixtures.sequences import make_ycbv_video  # noqa: E402

META_CONFIG = {"sam2-toy": ("sam2.1_hiera_t.yaml", TOY_OVERRIDES), "sam2-hiera-tiny": ("sam2.1_hiera_t.yaml", None)}
SEED = 3  # the parity test's random weights (tests/backend/sequences/test_sam2_memory.py)
NO_STOP = PropagationConfig(direction="forward", min_score=0.0, max_score_drop=1.0, max_area_ratio=1e9,
                            max_centroid_shift=1.0)


def _clip(root: Path, n_frames: int) -> list:
    make_ycbv_video(root, n_frames=n_frames)
    ds = open_dataset(root)
    return [ds[i] for i in dataset_sequences(ds)["video-0048"]]


def bench_size(name: str, clip: list, objs: list[int], reps: int, tmp: Path) -> dict:
    config, overrides = META_CONFIG[name]
    meta = build_meta_sam2(seed=SEED, video=True, config=config, overrides=overrides)
    with torch.no_grad():
        meta.sam_mask_decoder.pred_obj_score_head.layers[-1].bias.fill_(30.0)
    path = tmp / f"{name}.pt"
    torch.save({"model": meta.state_dict()}, path)
    ours = Sam2MemoryPropagator(memory_model(load_model(path)))
    jpg = tmp / f"{name}-jpg"
    jpg.mkdir()
    for i, f in enumerate(clip):
        cv2.imwrite(str(jpg / f"{i:05d}.jpg"), f.rgb[..., ::-1])
    images = torch.stack([prepare_image(f.rgb, meta.image_size, square=True)[0] for f in clip])
    n_tracked = len(clip) - 1

    def run_ours() -> Track:
        tr = Track(len(clip))
        for k in objs:
            tr.accept(k, 0, clip[0].instances == k)
        return ours.propagate(clip, tr, start=0, config=NO_STOP)

    def run_meta() -> dict:
        state = meta.init_state(str(jpg))
        state["images"] = images  # the same model inputs as ours (see the parity test)
        t0 = time.perf_counter()
        for k in objs:
            meta.add_new_mask(state, 0, k, clip[0].instances == k)
        out = {fi: {int(k): (m[n, 0] > 0).numpy() for n, k in enumerate(ids)}
               for fi, ids, m in meta.propagate_in_video(state)}
        return {"masks": out, "s": time.perf_counter() - t0}

    run_ours(), run_meta()  # warm-up
    t_ours, t_meta = [], []
    for _ in range(reps):
        t0 = time.perf_counter()
        tr = run_ours()
        t_ours.append((time.perf_counter() - t0) * 1e3 / n_tracked)
        ref = run_meta()
        t_meta.append(ref["s"] * 1e3 / n_tracked)
    ious = [iou(tr.get(k, f).mask, ref["masks"][f][k]) for f in range(1, len(clip)) for k in objs]
    ms_ours, ms_meta = statistics.median(t_ours), statistics.median(t_meta)
    return {"model": name, "image_size": int(meta.image_size), "frames": len(clip), "objects": len(objs),
            "ms_per_frame_ours": ms_ours, "ms_per_frame_meta": ms_meta, "ratio": ms_meta / ms_ours,
            "mask_iou_min": float(min(ious)), "mask_iou_mean": float(np.mean(ious))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", nargs="+", default=["sam2-toy"], choices=sorted(META_CONFIG))
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--objects", type=int, default=2, choices=(1, 2))
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    objs = [3, 8][: args.objects]
    with tempfile.TemporaryDirectory() as d:
        clip = _clip(Path(d) / "ycbv", args.frames)
        rows = [bench_size(n, clip, objs, args.reps, Path(d)) for n in args.sizes]
    cols = ["model", "image_size", "frames", "objects", "ms_per_frame_ours", "ms_per_frame_meta", "ratio",
            "mask_iou_min", "mask_iou_mean"]
    print(table(rows, cols))
    print(write_result("bench_sam2_video", {
        "machine": machine_info(), "threads": args.threads, "reps": args.reps, "frame_hw": list(clip[0].rgb.shape[:2]),
        "note": "median ms per tracked frame of a forward propagation from masks on frame 0; random weights "
                "(object-score head set to present); Meta's frames preloaded by init_state, ours preprocessed "
                "inside propagate", "rows": rows}))


if __name__ == "__main__":
    main()

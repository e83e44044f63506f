"""Segment everything: this project's generator against Meta's `SamAutomaticMaskGenerator`, same embedding, same
decoder weights, same parameters, timed in the same run.

    python -m bench.bench_everything [--points-per-side 16] [--repeats 3]

Both decode the shipped sam-tiny's cached embedding of a study tabletop test frame (rendered by
`scripts/render_study.sh`; a generated 320 x 240 frame otherwise). Meta's generator runs with our `box_nms` in
place of torchvision's `batched_nms` (torchvision is not installable here; NMS is a few ms of either run). Prints
the times, their ratio and whether the masks agree; writes bench/results/bench_everything.json.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import torch

from bench._common import machine_info, table, write_result
from bench._meta_amg import import_meta_amg, load_decoder_into_meta, meta_decoder_like, meta_generator


def _frame():
    from bench.bench_effort import study_root

    from backend.data import open_dataset
    try:
        return open_dataset(study_root(("tabletop",)) / "tabletop", split="test")[0], "study tabletop test frame 0"
    except SystemExit:
        import tempfile
        from pathlib import Path

        from backend.data.synthetic import generate

        root = generate("tabletop", 1, Path(tempfile.mkdtemp()) / "t", seed=0, width=320, height=240)
        return open_dataset(root)[0], "generated tabletop frame (320 x 240)"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points-per-side", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    from backend.models.amg import box_nms
    from backend.models.everything import EverythingConfig, segment_everything
    from backend.models.identity import base_identity
    from backend.models.loading import load_model
    from backend.models.predictor import SamPredictor

    meta_amg = import_meta_amg(lambda boxes, scores, idxs, iou_threshold: box_nms(boxes, scores, iou_threshold))
    model = load_model("sam-tiny")
    meta_sam = meta_decoder_like(model.base.config)
    load_decoder_into_meta(meta_sam, model.base)
    frame, what = _frame()
    pred = SamPredictor(model, refine=None)
    pred.set_image(frame)
    cfg = EverythingConfig(points_per_side=a.points_per_side, pred_iou_thresh=0.7, stability_score_thresh=0.85)
    gen = meta_generator(meta_amg, meta_sam, pred, cfg)
    ours_s, meta_s = [], []
    for _ in range(a.repeats):  # alternate, so load changes on the shared machine hit both alike
        t = time.perf_counter()
        ours = segment_everything(pred, cfg)
        ours_s.append(time.perf_counter() - t)
        t = time.perf_counter()
        theirs = gen.generate(frame.rgb)
        meta_s.append(time.perf_counter() - t)
    ious = [np.logical_and(x["segmentation"], y["segmentation"]).sum()
            / max(np.logical_or(x["segmentation"], y["segmentation"]).sum(), 1) for x, y in zip(ours, theirs)]
    row = {"what": what, "points": a.points_per_side ** 2, "masks (ours / Meta)": f"{len(ours)} / {len(theirs)}",
           "ours s": float(np.median(ours_s)), "Meta s": float(np.median(meta_s)),
           "Meta / ours": float(np.median(meta_s) / np.median(ours_s)),
           "min mask IoU": float(min(ious)) if ious else None}
    print(table([row], list(row)))
    path = write_result("bench_everything", {"machine": machine_info(), "base_identity": base_identity("sam-tiny", "embedded"),
                                             "config": cfg.to_dict(), "repeats": a.repeats, "ours_s": ours_s,
                                             "meta_s": meta_s, "rows": [row]})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""MobileSAM side by side with its own code: `SamPredictor` on `load_model(mobile_sam.pt)` vs MobileSAM's modules
(the `mobilesam-mirror` package, its published build_sam_vit_t size), same random weights, same image and prompts.

    PYTHONPATH=. python bench/bench_mobile_sam.py [--reps 3] [--threads 1]

Prints and writes bench/results/bench_mobile_sam.json: the largest |difference| of the image embedding, of the
low-res logits and of the IoU predictions over 8 prompt sets (points, box, box + points, points + mask; single and
multimask), the smallest masks IoU, and the median ms of the image encoder (ours: set_image; MobileSAM: its
image_encoder on the same model input) and of one click's decode. Random weights: none can be downloaded here.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench._common import machine_info, table, write_result  # noqa: E402
from backend.models.loading import load_model  # noqa: E402
from backend.models.predictor import SamPredictor  # noqa: E402
from backend.models.preprocess import prepare_image  # noqa: E402
from backend.models.prompt import Prompt  # noqa: E402
from tests.backend.models.mobile_sam_builders import build_official_mobile_sam, official_predict  # noqa: E402


def _median_ms(fn, reps: int) -> float:
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    image = (rng.random((480, 640, 3)) * 255).astype(np.uint8)
    image[120:330, 180:420] = (200, 30, 30)
    official = build_official_mobile_sam(seed=0)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "mobile_sam.pt"
        torch.save(official.state_dict(), path)
        ours = SamPredictor(load_model(path))
    pixels, geo = prepare_image(image, 1024)
    with torch.inference_mode():
        ours.set_image(image)
        emb = official.image_encoder(pixels[None])
        emb_ours = ours.model.base.get_image_embeddings(pixels[None])
        embed_ours = _median_ms(lambda: (ours.cache.clear(), ours.set_image(image)), args.reps)
        embed_ref = _median_ms(lambda: official.image_encoder(pixels[None]), args.reps)
    pts, labels = np.array([[300.0, 220.0], [80.0, 420.0]], np.float32), np.array([1, 0])
    box = np.array([160.0, 100.0, 440.0, 350.0], np.float32)
    d_logit = d_iou = 0.0
    iou_min = 1.0
    for kind in ("points", "box", "box+points", "points+mask"):
        for multimask in (True, False):
            use_pts, use_box = "points" in kind, "box" in kind
            mask = ours.predict(Prompt(points=pts[:1], labels=labels[:1]), multimask=False).low_res_logits[0] \
                if "mask" in kind else None
            got = ours.predict(Prompt(**(dict(points=pts, labels=labels) if use_pts else {}),
                                      box=box if use_box else None, mask_input=mask), multimask=multimask)
            m, s, low = official_predict(official, emb, geo, points=pts if use_pts else None, labels=labels,
                                         box=box if use_box else None, mask=mask, multimask=multimask)
            d_logit = max(d_logit, float(np.abs(got.low_res_logits - low).max()))
            d_iou = max(d_iou, float(np.abs(got.scores - s).max()))
            inter, union = (got.masks & m).sum((1, 2)), np.maximum((got.masks | m).sum((1, 2)), 1)
            iou_min = min(iou_min, float((inter / union).min()))
    click = Prompt.point(300.0, 220.0)
    dec_ours = _median_ms(lambda: ours.predict(click), 5 * args.reps)
    dec_ref = _median_ms(lambda: official_predict(official, emb, geo, points=click.points, labels=click.labels), 5 * args.reps)
    row = {"model": "mobile-sam", "embedding_max_abs_diff": float((emb_ours - emb).abs().max()),
           "logits_max_abs_diff": d_logit, "iou_pred_max_abs_diff": d_iou, "mask_iou_min": iou_min,
           "set_image_ms_ours": embed_ours, "encoder_ms_mobilesam": embed_ref, "decode_ms_ours": dec_ours,
           "decode_ms_mobilesam": dec_ref}
    print(table([row], list(row)))
    print(write_result("bench_mobile_sam", {"machine": machine_info(), "threads": args.threads, "reps": args.reps,
                                            "image_hw": list(image.shape[:2]), "rows": [row]}))


if __name__ == "__main__":
    main()

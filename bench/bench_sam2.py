"""SAM 2's image path side by side with Meta's own: `SamPredictor` on the converted `Sam2Model` vs Meta's
`SAM2ImagePredictor` (the `sam2` package), same random weights, same image and clicks, one process.

    PYTHONPATH=. python bench/bench_sam2.py [--sizes sam2-toy sam2-hiera-tiny] [--reps 3]

Prints a table and writes bench/results/bench_sam2.json: per size, the median ms of set_image (the Hiera encoder)
and of one click's decode, for both, their ratio (Meta / ours: > 1 = ours faster), and the masks' IoU.
Random weights: no SAM 2 weights can be downloaded here; speed does not depend on the values.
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
from backend.models.prompt import Prompt  # noqa: E402
from tests.backend.models.sam2_builders import build_meta_sam2, meta_image_predictor  # noqa: E402

META_CONFIG = {"sam2-toy": ("sam2.1_hiera_t.yaml", "toy"), "sam2-hiera-tiny": ("sam2.1_hiera_t.yaml", None),
               "sam2-hiera-small": ("sam2.1_hiera_s.yaml", None)}


def _median_ms(fn, reps: int) -> float:
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def bench_size(name: str, reps: int, image: np.ndarray) -> dict:
    from tests.backend.models.sam2_builders import TOY_OVERRIDES

    config, toy = META_CONFIG[name]
    meta = build_meta_sam2(seed=0, config=config, overrides=TOY_OVERRIDES if toy else None)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"{name}.pt"
        torch.save({"model": meta.state_dict()}, path)
        ours = SamPredictor(load_model(path))
    ref = meta_image_predictor(meta)
    x, y = image.shape[1] * 0.4, image.shape[0] * 0.45
    with torch.inference_mode():
        ours.set_image(image), ref.set_image(image)  # warm-up
        embed_ours = _median_ms(lambda: (ours.cache.clear(), ours.set_image(image)), reps)
        embed_meta = _median_ms(lambda: ref.set_image(image), reps)
        prompt = Prompt.point(x, y)
        dec_ours = _median_ms(lambda: ours.predict(prompt, refine=False), 5 * reps)
        dec_meta = _median_ms(lambda: ref.predict(point_coords=np.array([[x, y]]), point_labels=np.array([1])), 5 * reps)
        a = ours.predict(prompt, refine=False).masks
        b = ref.predict(point_coords=np.array([[x, y]]), point_labels=np.array([1]))[0].astype(bool)
    iou = float(((a & b).sum((1, 2)) / np.maximum((a | b).sum((1, 2)), 1)).min())
    return {"model": name, "image_size": ours.model.image_size, "set_image_ms_ours": embed_ours,
            "set_image_ms_meta": embed_meta, "set_image_ratio": embed_meta / embed_ours, "decode_ms_ours": dec_ours,
            "decode_ms_meta": dec_meta, "decode_ratio": dec_meta / dec_ours, "mask_iou_min": iou}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", nargs="+", default=["sam2-toy", "sam2-hiera-tiny"], choices=sorted(META_CONFIG))
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    image = (rng.random((480, 640, 3)) * 255).astype(np.uint8)
    rows = [bench_size(n, args.reps, image) for n in args.sizes]
    cols = ["model", "image_size", "set_image_ms_ours", "set_image_ms_meta", "set_image_ratio", "decode_ms_ours",
            "decode_ms_meta", "decode_ratio", "mask_iou_min"]
    print(table(rows, cols))
    print(write_result("bench_sam2", {"machine": machine_info(), "threads": args.threads, "reps": args.reps,
                                      "image_hw": list(image.shape[:2]), "rows": rows}))


if __name__ == "__main__":
    main()

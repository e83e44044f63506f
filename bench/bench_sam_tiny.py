"""Benchmark: quality of the shipped sam-tiny weights.

Held-out natural images (seed 424242+, never used in training: training streams use seeds [0, step]) at
640x480, and zero-shot on each synthetic robotic domain, with the deterministic prompts of docs/design.md (interior
point farthest from the boundary; tight box), mIoU per object instance and boundary F1 at 2 px, through the
project's evaluator at full resolution. Targets on natural: point mIoU >= 0.70, box mIoU >= 0.80.

Usage: .venv/bin/python bench/bench_sam_tiny.py [--natural 200] [--synth datasets/synth] [--max-frames 20]
       [--weights FILE] [--seed N] [--refine model|none]
--weights evaluates other sam-tiny weights (a .safetensors file or a pretraining checkpoint.pt) instead of the
shipped ones; --seed draws the natural images from another seed. Choose between candidate weights on a
validation seed (e.g. --seed 515151 --synth none), never on the default test seed, then report the default.
Masks are upscaled to the frame as the studio shows them: for sam-tiny through the colour-guided filter of
backend/models/refine.py (its parameters chosen on validation seed 515151); --refine none measures SAM's plain
bilinear upscale of the same logits.
Robotic domains are read from <synth>/<domain> (test split when it has one); missing ones are skipped. All
--natural images are evaluated (--max-frames applies to the robotic domains); the natural instances are also
broken down by their area at the model's input, where small fragments are a few pixels; the row "natural rendered
at SxS*3/4" (S = the model's input side) evaluates the same seeds rendered directly at sam-tiny's input size (no resize of a camera frame).
The natural mIoU comes with a 95 % interval from a bootstrap over frames (the instances of one frame share its
scene, so frames are the unit). 200 frames since the step-18800 weights: at the earlier 48 the interval was
about +-0.04 and another seed's 48 frames scored 0.05 higher; the first 48 frames' scores are still printed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from backend.data.synthetic.natural import render_natural  # noqa: E402
from backend.models.embedded import embedded_metrics, load_embedded  # noqa: E402
from backend.models.loading import load_checkpoint  # noqa: E402
from backend.training.evaluator import MODEL_DEFAULT, evaluate  # noqa: E402
from backend.training.model import AdaptedSAM  # noqa: E402
from backend.study.statistics import frame_bootstrap_ci  # noqa: E402
from bench._common import machine_info, table, write_result  # noqa: E402

DOMAINS = ("tabletop", "transparent", "clutter", "bin", "sequence", "textureless")
NATURAL_SEED = 424242
FIRST_FRAMES = 48  # frames per benchmark run before the step-18800 weights; their scores are printed for comparison
SIZE_BINS = ((0, 16), (16, 64), (64, 256), (256, 1e9))  # instance area at the model input, pixels


def load_weights(path: Path | None) -> tuple[torch.nn.Module, dict]:
    """The shipped sam-tiny and its card, or the model in `path` (safetensors, or a pretraining checkpoint whose
    `model` entry `load_checkpoint` unwraps) and a card holding its step when the file records one."""
    if path is None:
        return load_embedded("sam-tiny"), embedded_metrics("sam-tiny") or {}
    model, _ = load_checkpoint(path)
    step = None
    if path.suffix != ".safetensors":  # mmap: reads the step, not the tensors a second time
        step = torch.load(path, map_location="cpu", weights_only=True, mmap=True).get("step")
    return model, {"step": step}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--natural", type=int, default=200, help="held-out natural images")
    ap.add_argument("--synth", type=Path, default=ROOT / "datasets" / "synth")
    ap.add_argument("--max-frames", type=int, default=20, help="frames per robotic domain")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--weights", type=Path, default=None,
                    help="other sam-tiny weights: .safetensors or a pretraining checkpoint.pt (default: shipped)")
    ap.add_argument("--refine", choices=("model", "none"), default="model",
                    help="mask upscale: the model's own (sam-tiny: the colour-guided filter the studio applies, "
                         "the benchmark) or none (SAM's bilinear upscale of the low-res logits)")
    ap.add_argument("--seed", type=int, default=NATURAL_SEED,
                    help=f"seed of the natural images (default {NATURAL_SEED}, the test seed)")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    sam, card = load_weights(a.weights)
    model = AdaptedSAM(sam, None, method="zero-shot").eval()
    natural = [render_natural(np.random.default_rng([a.seed, i]), width=640, height=480)
               for i in range(a.natural)]
    data: dict[str, object] = {}
    for d in DOMAINS:
        root = a.synth / d
        if (root / "metadata.json").exists() or root.exists():
            data[d] = str(root)
    S = int(sam.config.vision_config.image_size)
    small = [render_natural(np.random.default_rng([a.seed, i]), width=S, height=S * 3 // 4) for i in range(a.natural)]
    # all --natural images; the same seeds rendered at the input size show what the camera-frame resize costs
    refine = MODEL_DEFAULT if a.refine == "model" else None
    nat_res = evaluate(model, {"natural (held-out)": natural, f"natural rendered at {S}x{S * 3 // 4}": small}, split=None,
                       refine=refine).datasets
    res = evaluate(model, data, split=None, max_frames=a.max_frames if a.max_frames else None, refine=refine) \
        if data else None
    rows = []
    for name, r in (nat_res | (res.datasets if res else {})).items():
        rows.append({"dataset": name, "frames": r["n_frames"], "instances": r["n_instances"],
                     "point mIoU": r["point"]["miou"], "box mIoU": r["box"]["miou"],
                     "point BF1@2px": r["point"]["bf1_2px"], "box BF1@2px": r["box"]["bf1_2px"],
                     "ms/frame": r["latency_ms"]["frame"]})
    cols = ["dataset", "frames", "instances", "point mIoU", "box mIoU", "point BF1@2px", "box BF1@2px", "ms/frame"]
    mask_refine = nat_res["natural (held-out)"]["mask_refine"]
    print(f"sam-tiny weights at pretraining step {card.get('step')} ({a.weights or 'shipped'}), natural seed {a.seed}, "
          f"masks upscaled {'by the guided filter ' + str(mask_refine) if mask_refine else 'bilinearly (no refinement)'}")
    print(table(rows, cols))
    nat = nat_res["natural (held-out)"]
    # where the natural errors are: instances by their area at the model input (what the encoder sees)
    scale = (S / max(natural[0].width, natural[0].height)) ** 2
    areas = np.array([(f.instances == k).sum() * scale for f in natural for k in f.instance_ids])
    pi, bi = np.array(nat["per_instance"]["point_iou"]), np.array(nat["per_instance"]["box_iou"])
    assert len(areas) == len(pi), "per-instance scores and areas out of step"
    frame_of = np.repeat(np.arange(len(natural)), [len(f.instance_ids) for f in natural])
    ci = {k: frame_bootstrap_ci(v, frame_of) for k, v in (("point", pi), ("box", bi))}
    print(f"natural (held-out, {len(natural)} frames) with 95 % intervals from a bootstrap over frames: "
          + ", ".join(f"{k} mIoU {c.mean:.3f} [{c.low:.3f}, {c.high:.3f}]" for k, c in ci.items()))
    first = frame_of < FIRST_FRAMES  # the frames of the earlier, smaller protocol, to compare with old runs
    first_rec = {"frames": min(FIRST_FRAMES, len(natural)), "point_miou": float(pi[first].mean()),
                 "box_miou": float(bi[first].mean())}
    if len(natural) > FIRST_FRAMES:
        print(f"  its first {FIRST_FRAMES} frames (the earlier, smaller protocol): point {first_rec['point_miou']:.3f}, "
              f"box {first_rec['box_miou']:.3f}")
    size_rows = []
    for lo, hi in SIZE_BINS:
        sel = (areas >= lo) & (areas < hi)
        if sel.any():
            size_rows.append({"area at input (px)": f"[{lo}, {hi})" if hi < 1e9 else f">= {lo}", "instances": int(sel.sum()),
                              "share": float(sel.mean()), "point mIoU": float(pi[sel].mean()),
                              "box mIoU": float(bi[sel].mean())})
    print(f"natural (held-out) by instance area at the {S} px input:")
    print(table(size_rows, ["area at input (px)", "instances", "share", "point mIoU", "box mIoU"]))
    targets = {"point_miou>=0.70": nat["point"]["miou"] >= 0.70, "box_miou>=0.80": nat["box"]["miou"] >= 0.80}
    print("targets:", targets)
    # the shipped weights on the test seed are the benchmark; any other run is kept apart, one file per weights + seed
    name = ("bench_sam_tiny" if a.weights is None and a.seed == NATURAL_SEED and a.refine == "model"
            else f"bench_sam_tiny__{a.weights.stem if a.weights else 'shipped'}__seed{a.seed}"
                 + ("__bilinear" if a.refine == "none" else ""))
    write_result(name, {"machine": machine_info(), "weights_step": card.get("step"), "weights": str(a.weights or "shipped"),
                        "weights_card_metrics": card.get("metrics"), "rows": rows, "targets_met": targets,
                        "mask_refine": mask_refine,
                        "natural_seed": a.seed, "resolution": "640x480", "natural_by_size": size_rows,
                        "natural_frames": len(natural), "natural_first_frames": first_rec,
                        "natural_ci95_frame_bootstrap": {k: c.to_dict() for k, c in ci.items()}})


if __name__ == "__main__":
    main()

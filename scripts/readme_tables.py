"""Print README's sam-tiny quality tables from the JSON the benchmarks wrote (nothing typed by hand).

    .venv/bin/python scripts/readme_tables.py

Reads bench/results/bench_sam_tiny.json (zero-shot quality at 640x480; and its --refine none twin, the same
logits with SAM's bilinear upscale, bench_sam_tiny__shipped__seed424242__bilinear.json),
backend/models/weights/adapters/SUMMARY.json (shipped adapters on each domain's test split) and
bench/results/grasping/<scenario>/grasping.json (the grasping summary: success and mask IoU per scenario, and
each model's success difference from zero-shot with its Holm-corrected p).
"""

from __future__ import annotations

import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOMAINS = ("tabletop", "transparent", "clutter", "bin", "sequence", "textureless")


def main() -> None:
    bench = json.loads((ROOT / "bench/results/bench_sam_tiny.json").read_text())
    print(f"bench_sam_tiny (weights step {bench['weights_step']}, card {bench['weights_card_metrics']}):\n")
    plain_path = ROOT / f"bench/results/bench_sam_tiny__shipped__seed{bench['natural_seed']}__bilinear.json"
    plain = {r["dataset"]: r for r in json.loads(plain_path.read_text())["rows"]} if plain_path.exists() else {}
    print(f"masks: {bench.get('mask_refine') or 'bilinear'}; bilinear columns from {plain_path.name if plain else '-'}\n")
    print("| dataset | point mIoU | box mIoU | point BF1@2px | bilinear upscale: point / box / BF1 |\n|---|---|---|---|---|")
    for r in bench["rows"]:
        q = plain.get(r["dataset"])
        extra = f"{q['point mIoU']:.3f} / {q['box mIoU']:.3f} / {q['point BF1@2px']:.3f}" if q else ""
        print(f"| {r['dataset']} | {r['point mIoU']:.3f} | {r['box mIoU']:.3f} | {r['point BF1@2px']:.3f} | {extra} |")
    if bench.get("natural_ci95_frame_bootstrap"):
        ci = bench["natural_ci95_frame_bootstrap"]
        print(f"\nnatural, {bench['natural_frames']} frames, 95 % frame-bootstrap intervals: "
              + ", ".join(f"{k} {c['mean']:.3f} [{c['low']:.3f}, {c['high']:.3f}]" for k, c in ci.items())
              + f"; first frames {bench.get('natural_first_frames')}")
    s = json.loads((ROOT / "backend/models/weights/adapters/SUMMARY.json").read_text())
    print(f"\nshipped adapters (weights step {s['weights_step']}):\n")
    print("| model | " + " | ".join(DOMAINS) + " | mean | box mean |\n|---" * 1 + "|---" * (len(DOMAINS) + 2) + "|")
    for key, label in (("zero-shot", "sam-tiny zero-shot"), ("lora", "+ LoRA r 8 (RGB, no edge loss)"),
                       ("repsam", "+ RepSAM (CKA ranks, depth fusion, edge loss)")):
        t = s[key]["test"]
        pts = [t[d]["point"]["miou"] for d in DOMAINS]
        box = [t[d]["box"]["miou"] for d in DOMAINS]
        print(f"| {label} | " + " | ".join(f"{v:.3f}" for v in pts)
              + f" | {sum(pts) / len(pts):.3f} | {sum(box) / len(box):.3f} |")

    grasping()


SCENARIOS = ("standard", "transparent", "clutter", "bin")
GRASP_LABELS = {"oracle": "oracle (GT mask)", "box-only": "box-only", "sam-tiny": "sam-tiny zero-shot",
                "backend/models/weights/adapters/lora": "+ LoRA (shipped)",
                "backend/models/weights/adapters/repsam": "+ RepSAM (shipped)"}


def grasping() -> None:
    reps = {}
    for sc in SCENARIOS:
        p = ROOT / "bench/results/grasping" / sc / "grasping.json"
        if p.exists():
            reps[sc] = json.loads(p.read_text())
    if not reps:
        return
    first = next(iter(reps.values()))
    print(f"\ngrasping ({len(first['seeds'])} seeds x {first['trials']} trials; complete: "
          f"{all(r['complete'] for r in reps.values())}; no-target scenes: "
          + ", ".join(f"{sc} {r['aggregates'][0].get('n_no_target', 0)}" for sc, r in reps.items()) + "):\n")
    print("| model | " + " | ".join(f"{sc} success % (mask IoU)" for sc in reps) + " |")
    print("|---" * (len(reps) + 1) + "|")
    for m in first["models"]:
        cells = []
        for r in reps.values():
            a = next(x for x in r["aggregates"] if x["model"] == m)
            cell = f"{100 * a['mean']['success']:.1f} ± {100 * a['std']['success']:.1f} ({a['mean']['iou']:.2f})"
            t = a.get("test")
            if t and t.get("p_holm") is not None:
                cell += f"; {100 * t['diff']:+.1f} pp, p {t['p_holm']:.2g}" + (" *" if t.get("significant") else "")
            cells.append(cell)
        print(f"| {GRASP_LABELS.get(m, m)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()

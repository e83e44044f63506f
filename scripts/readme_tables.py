"""Print README's sam-tiny quality tables from the JSON the benchmarks wrote (nothing typed by hand).

    .venv/bin/python scripts/readme_tables.py

Reads bench/results/bench_sam_tiny.json (zero-shot quality at 640x480) and
backend/models/weights/adapters/SUMMARY.json (shipped adapters on each domain's test split).
"""

from __future__ import annotations

import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOMAINS = ("tabletop", "transparent", "clutter", "bin", "sequence", "textureless")


def main() -> None:
    bench = json.loads((ROOT / "bench/results/bench_sam_tiny.json").read_text())
    print(f"bench_sam_tiny (weights step {bench['weights_step']}, card {bench['weights_card_metrics']}):\n")
    print("| dataset | point mIoU | box mIoU | point BF1@2px |\n|---|---|---|---|")
    for r in bench["rows"]:
        print(f"| {r['dataset']} | {r['point mIoU']:.3f} | {r['box mIoU']:.3f} | {r['point BF1@2px']:.3f} |")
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


if __name__ == "__main__":
    main()

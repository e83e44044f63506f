"""Command line: every labelled instance of a dataset split through one or more models, with attributes.

    python -m backend.evaluation --model sam-tiny --model sessions/runs/lora-transparent-s42 \
        --dataset datasets/synth/transparent --split test --prompt both --out sessions/evaluations/transparent

    python -m backend.evaluation --model sam-tiny --dataset datasets/study/transparent --prompt clicks \
        --max-clicks 20 --out sessions/evaluations/transparent-clicks     # annotation effort: NoC@85/90

Writes <out>/instances.jsonl (one record per instance, model and prompt), <out>/summary.json (per-model means and
the same by area, depth validity, distance, border, occlusion and material) and prints the worst instances.
Interrupted runs resume.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from backend.config_cli import Flag, add_config_flags, config_values, flag_fields
from backend.errors import RepSAMError
from backend.evaluation.config import EvaluationConfig


# where a flag's name or parser differs from the field's (--split all: every frame)
FLAGS = {"models": Flag("--model", required=True), "dataset": Flag(required=True), "out": Flag(required=True),
         "split": Flag(type=lambda s: None if s == "all" else s), "min_area_px": Flag("--min-area"),
         "labels": Flag("--label")}


FIELDS = None  # every EvaluationConfig field is a flag


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m backend.evaluation", description=__doc__.split("\n\n")[0])
    add_config_flags(p, EvaluationConfig, FIELDS, flags=FLAGS)
    p.add_argument("--device", default="cpu")
    p.add_argument("--backend", choices=("torch", "onnxruntime", "openvino", "onnxruntime-int8"), default="torch",
                   help="what computes image embeddings (the exported encoder for onnxruntime / openvino, its "
                        "dynamic-int8 version for onnxruntime-int8)")
    p.add_argument("--no-merged-adapters", action="store_true",
                   help="run a PEFT adapter unmerged (PEFT's forward) instead of merged into a copy of the encoder")
    p.add_argument("--worst", type=int, default=10, help="print this many worst instances")
    return p


def run(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status (2 for an error the user can fix)."""
    args = build_parser().parse_args(argv)
    from backend.evaluation.records import scan_records
    from backend.evaluation.runner import evaluate_dataset

    try:
        fields = flag_fields(EvaluationConfig, FIELDS, flags=FLAGS)
        cfg = EvaluationConfig.from_dict(config_values(args, fields, keep_none=True))
        from tqdm import tqdm

        bar = tqdm(total=0, unit="frame", file=sys.stderr)

        def progress(done: int, total: int, msg: str) -> None:
            bar.total, bar.n = total, done
            bar.set_postfix_str(msg)
            bar.refresh()
        summary = evaluate_dataset(cfg, device=args.device, progress=progress,
                                   merged_adapters=not args.no_merged_adapters,
                                   backend=args.backend)
        bar.close()
    except RepSAMError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{'model':40} {'prompt':6} {'n':>6} {'mIoU':>7} {'BF1':>7}")
    for m, per in summary["overall"].items():
        for p, st in per.items():
            print(f"{m[-40:]:40} {p:6} {st['n']:>6} {st['iou'] or float('nan'):>7.3f} {st['bf1'] or float('nan'):>7.3f}")
    for attr, order in summary["bins"].items():
        print(f"\nby {attr}: " + "  ".join(order))
        for m, per in summary["by"][attr].items():
            for p, bins in per.items():
                cells = "  ".join(f"{b}: {s['iou']:.2f} (n={s['n']})" for b, s in bins.items() if s["iou"] is not None)
                print(f"  {m[-30:]:30} {p:5} {cells}")
    if "effort" in summary:
        eff = summary["effort"]
        print(f"\n{'model':40} {'n':>5} {'NoC@85':>7} {'NoC@90':>7} {'>20@90':>6} {'mIoU@1':>7} {'mIoU@5':>7}")
        for m, st in eff["overall"].items():
            at = st["miou_at"]
            print(f"{m[-40:]:40} {st['n']:>5} {st['noc85']:>7.2f} {st['noc90']:>7.2f} {st['fail90']:>6} "
                  f"{at[0]:>7.3f} {at[min(4, len(at) - 1)]:>7.3f}")
    scan = scan_records(f"{args.out}/instances.jsonl")
    for n, why in scan.skipped[:10]:
        print(f"warning: {args.out}/instances.jsonl line {n} skipped: {why}", file=sys.stderr)
    if len(scan.skipped) > 10:
        print(f"warning: {len(scan.skipped) - 10} more lines skipped", file=sys.stderr)
    recs = sorted((r for r in scan.records if not r.get("empty")), key=lambda r: r["iou"])
    print(f"\nworst {args.worst}:")
    for r in recs[: args.worst]:
        print(f"  frame {r['frame_index']} instance {r['instance_id']} {r['model'][-30:]} {r['prompt']}: IoU "
              f"{r['iou']:.3f}, area {r.get('area_px', '-')} px, depth valid {r.get('depth_valid', float('nan')):.2f}, "
              f"material {r.get('material', '-')}")
    print(f"wrote {args.out}/instances.jsonl and {args.out}/summary.json")
    return 0


if __name__ == "__main__":
    sys.exit(run())

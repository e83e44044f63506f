"""Fine-tune SAM from the command line.

    python -m backend.training --config cfg.json                 # a FinetuneConfig as JSON
    python -m backend.training --dataset toy --method lora --rank 8 --steps 200 --weights random
    python -m backend.training --method repsam --ranks '{"0": 16, "1": 16, "11": 4}' --depth --dataset DIR
    python -m backend.training --evaluate sessions/runs/<run> --dataset DIR --split test

Flags override the fields of --config. The run folder is <workspace>/runs/<run_name>/; running the same command
again resumes from its checkpoint.
"""

from __future__ import annotations

import argparse
import json
import sys

from backend.errors import RepSAMError
from backend.training.config import METHODS, FinetuneConfig


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m backend.training", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", help="FinetuneConfig JSON file")
    ap.add_argument("--evaluate", metavar="RUN_DIR", help="evaluate a finished run instead of training")
    ap.add_argument("--split", default="test", help="split evaluated by --evaluate (default test)")
    ap.add_argument("--dataset", help="dataset root or 'toy'")
    ap.add_argument("--fmt", help="dataset format (default: detect)")
    ap.add_argument("--method", choices=METHODS)
    ap.add_argument("--rank", type=int, help="LoRA/DoRA rank")
    ap.add_argument("--ranks", help="RepSAM ranks as JSON {block: rank}, or a RankPlan JSON file with 'ranks'")
    ap.add_argument("--vera-rank", type=int)
    ap.add_argument("--adapter-width", type=int)
    ap.add_argument("--depth", action="store_true", default=None, help="enable depth fusion")
    ap.add_argument("--edge-weight", type=float, help="lambda of the edge loss (0 = off)")
    ap.add_argument("--steps", type=int)
    ap.add_argument("--epochs", type=int)
    ap.add_argument("--batch-images", type=int)
    ap.add_argument("--grad-accum", type=int)
    ap.add_argument("--lr", type=float)
    ap.add_argument("--seed", type=int)
    ap.add_argument("--weights", help="'embedded', 'random' or a safetensors path")
    ap.add_argument("--model", help="registry name (default sam-tiny)")
    ap.add_argument("--image-size", type=int, help="model input side in px (default: the model's own, 384 for "
                    "sam-tiny; 256 trains about 3.5x faster)")
    ap.add_argument("--workspace")
    ap.add_argument("--run-name")
    ap.add_argument("--max-val-frames", type=int)
    ap.add_argument("--eval-at", help="comma-separated steps to also evaluate at (a learning curve in curve.jsonl)")
    ap.add_argument("--device", help="cpu / cuda (default: cuda when available)")
    ap.add_argument("--threads", type=int, help="torch CPU threads")
    ap.add_argument("--no-progress", action="store_true")
    return ap


def _ranks(text: str) -> dict[int, int]:
    from pathlib import Path

    d = json.loads(Path(text).read_text()) if not text.lstrip().startswith("{") else json.loads(text)
    return {int(k): int(v) for k, v in d.get("ranks", d).items()}


def build_config(a: argparse.Namespace) -> FinetuneConfig:
    """The FinetuneConfig of parsed arguments (--config first, flags override)."""
    from pathlib import Path

    d = FinetuneConfig.from_json(Path(a.config).read_text()).to_dict() if a.config else FinetuneConfig().to_dict()
    top = {"dataset": a.dataset, "fmt": a.fmt, "steps": a.steps, "epochs": a.epochs, "batch_images": a.batch_images,
           "grad_accum": a.grad_accum, "lr": a.lr, "seed": a.seed, "weights": a.weights, "model": a.model,
           "workspace": a.workspace, "run_name": a.run_name, "max_val_frames": a.max_val_frames,
           "image_size": a.image_size,
           "eval_at": [int(v) for v in a.eval_at.split(",") if v.strip()] if a.eval_at else None}
    d.update({k: v for k, v in top.items() if v is not None})
    ad = {"method": a.method, "rank": a.rank, "vera_rank": a.vera_rank, "adapter_width": a.adapter_width,
          "ranks": _ranks(a.ranks) if a.ranks else None}
    d["adapter"].update({k: v for k, v in ad.items() if v is not None})
    if a.depth:
        d["depth"]["enabled"] = True
    if a.edge_weight is not None:
        d["loss"]["edge_weight"] = a.edge_weight
    return FinetuneConfig.from_dict(d)


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    try:
        if a.evaluate:
            from backend.training.evaluator import evaluate
            from backend.training.run import load_run

            model = load_run(a.evaluate, device=a.device or "cpu")
            ds = a.dataset or model.config.dataset
            res = evaluate(model, ds, split=a.split, fmt=a.fmt or model.config.fmt, max_frames=a.max_val_frames)
            print(json.dumps(res.overall, indent=1))
            return 0
        cfg = build_config(a)
        from backend.training.trainer import finetune

        bar = None
        if not a.no_progress:
            from tqdm import tqdm

            bar = tqdm(desc=cfg.resolved_run_name, dynamic_ncols=True)

        def progress(ev) -> None:
            if bar is None:
                return
            bar.total = ev.total
            bar.n = ev.step
            eta = f"{ev.eta_s:.0f}s" if ev.eta_s is not None else "?"
            bar.set_postfix_str(f"{ev.phase} loss={ev.loss:.4f} lr={ev.lr:.2e} eta={eta}")
            bar.refresh()

        res = finetune(cfg, progress=progress, device=a.device, threads=a.threads)
        if bar is not None:
            bar.close()
        ov = res.metrics.get("eval", {}).get("overall", {})
        print(json.dumps({"run_dir": str(res.run_dir), "steps": res.steps_done, "trainable": res.trainable,
                          "point": ov.get("point"), "box": ov.get("box")}, indent=1))
        return 0
    except RepSAMError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

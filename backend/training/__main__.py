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

from backend.config_cli import (Flag, add_config_flags, comma_ints, config_values, field_help, flag_fields,
                                merge_values)
from backend.errors import RepSAMError
from backend.training.config import METHODS, FinetuneConfig


# FinetuneConfig fields offered as flags: every scalar of the run, and the adapter / depth / loss fields the
# commands in the docs use (the rest through --config).
FIELDS = ([f for f in FinetuneConfig.__dataclass_fields__ if f not in FinetuneConfig._nested]
          + ["adapter.method", "adapter.rank", "adapter.ranks", "adapter.vera_rank", "adapter.adapter_width",
             "depth.enabled", "loss.edge_weight"])


def _ranks(text: str) -> dict[int, int]:
    """--ranks: JSON {block: rank}, or a RankPlan JSON file with 'ranks'."""
    from pathlib import Path

    try:
        d = json.loads(Path(text).read_text()) if not text.lstrip().startswith("{") else json.loads(text)
        return {int(k): int(v) for k, v in d.get("ranks", d).items()}
    except (OSError, ValueError, AttributeError) as e:
        raise argparse.ArgumentTypeError(f"expected JSON {{block: rank}} or a RankPlan JSON file, got {text!r} "
                                         f"({e})") from e


# where a flag's name, parser or help differs from what the field gives (AdapterConfig documents its fields in
# its docstring, so their help is written here)
FLAGS = {
    "adapter.method": Flag("--method", choices=METHODS, help="adaptation method"),
    "adapter.rank": Flag("--rank", help="LoRA/DoRA rank (and RepSAM's rank of a block missing from --ranks)"),
    "adapter.ranks": Flag("--ranks", type=_ranks, help="RepSAM ranks as JSON {block: rank}, or a RankPlan JSON "
                                                       "file with 'ranks'"),
    "adapter.vera_rank": Flag("--vera-rank", help="VeRA's shared projection rank (default: its own choice)"),
    "adapter.adapter_width": Flag("--adapter-width", help="bottleneck-adapter width"),
    "depth.enabled": Flag("--depth", help=field_help(FinetuneConfig, "depth.enabled")),
    "eval_at": Flag(type=comma_ints, metavar="STEPS",
                    help="comma-separated steps to also evaluate at (a learning curve in curve.jsonl)"),
}


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m backend.training", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", help="FinetuneConfig JSON file")
    ap.add_argument("--evaluate", metavar="RUN_DIR", help="evaluate a finished run instead of training")
    ap.add_argument("--split", default="test", help="split evaluated by --evaluate (default test)")
    ap.add_argument("--device", help="cpu / cuda (default: cuda when available)")
    ap.add_argument("--threads", type=int, help="torch CPU threads")
    ap.add_argument("--no-progress", action="store_true")
    add_config_flags(ap.add_argument_group("run (FinetuneConfig; flags override --config)"), FinetuneConfig, FIELDS,
                     flags=FLAGS, defaults=False)
    return ap


def build_config(a: argparse.Namespace) -> FinetuneConfig:
    """The FinetuneConfig of parsed arguments (--config first, flags override)."""
    from pathlib import Path

    d = FinetuneConfig.from_json(Path(a.config).read_text()).to_dict() if a.config else FinetuneConfig().to_dict()
    flags = config_values(a, flag_fields(FinetuneConfig, FIELDS, flags=FLAGS))
    return FinetuneConfig.from_dict(merge_values(d, flags))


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

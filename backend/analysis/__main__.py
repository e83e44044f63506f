"""Command line: per-block domain CKA between a source dataset and one or more target datasets, with the
same-domain floor; or the paired CKA between a base model and a fine-tuned one ("which blocks moved").

    python -m backend.analysis --model sam-tiny --source datasets/synth/natural \
        --target datasets/synth/transparent datasets/synth/clutter --seeds 5 --n-images 40 --out bench/results/cka/
    python -m backend.analysis --measure paired --model sam-tiny --other sessions/runs/<run> \
        --source datasets/synth/transparent

Writes one report JSON per target (and per-target rank plans) and one combined PNG (or an ASCII plot when
matplotlib is missing), and prints the per-layer table with the floor, the shifted blocks and the plan.
`--model random:sam-tiny` analyses a random-init model and labels it so.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
from collections.abc import Sequence
from pathlib import Path

from backend.analysis.config import AnalysisConfig
from backend.config_cli import add_config_flags
from backend.errors import CheckpointError, ModelError, RepSAMError

DEFAULT_OUT = Path("sessions") / "analysis"


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "-", text).strip("-") or "x"


def load_model(name: str, *, device: str = "cpu"):
    """A registry name (its pretrained weights), `random:<name>` (random init, seed 0, labelled so), or a path (a
    checkpoint or fine-tune run folder): `backend.models.loading.load_model`."""
    from backend.models.loading import load_model as load

    try:
        return load(Path(name).expanduser() if Path(name).expanduser().exists() else name, device=device)
    except CheckpointError as e:
        raise ModelError(f"cannot load pretrained {name!r}: {e}. Use --model random:{name} for a random-init "
                         "model (labelled as such in the report)") from e


def _replan(args, plan_ranks, format_table, ascii_plot, save_png) -> int:
    """Plans, table and PNG from saved reports (allocation rules change without re-measuring)."""
    from backend.analysis.report import LayerSimilarityReport

    try:
        reports = [LayerSimilarityReport.load(p) for p in args.reports]
        plans = []
        for path, report in zip(args.reports, reports):
            if args.plan != "none" and report.measure == "domain":
                plan = plan_ranks(report, args.plan)
                plans.append(plan)
                out = args.out / "plans" / f"{path.stem}__{args.plan}.json"
                plan.save(out)
                print(f"wrote {out}: ranks {[plan.ranks[i] for i in sorted(plan.ranks)]}; {plan.method}")
        print(format_table(reports, plan=plans[0] if len(plans) == 1 else None))
        print(ascii_plot(reports))
        src = Path(reports[0].source).name
        png = save_png(reports, args.out / f"{_slug(reports[0].model)}__{_slug(src)}.png",
                       plan=plans[0] if len(plans) == 1 else None)
        print(f"wrote {png}" if png is not None else "note: matplotlib is not installed, so no PNG was written")
    except RepSAMError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


def _identity(name: str) -> str | None:
    """`<model>@sha256:<16 hex>` of a registry model's shipped weights or a weights file; None otherwise."""
    from backend.models.registry import MODELS

    try:
        from backend.models.identity import base_identity

        if name in MODELS:
            return base_identity(name, "embedded")
        path = Path(name).expanduser()
        return base_identity("custom", str(path)) if path.is_file() else None
    except RepSAMError:
        return None


def _bar(label: str, off: bool):
    """A tqdm progress callback (None when off)."""
    if off:
        return None
    from tqdm import tqdm

    bar = tqdm(total=0, desc=label, unit="img", file=sys.stderr, leave=False)

    def progress(done: int, total: int) -> None:
        bar.total, bar.n = total, done
        bar.refresh()
        if done >= total:
            bar.close()
    return progress


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m backend.analysis", description=__doc__.split("\n\n")[0])
    add_config_flags(p, AnalysisConfig, ["measure"])
    p.add_argument("--model", default="sam-tiny", help="registry name (pretrained), random:<name>, or a path")
    p.add_argument("--other", default=None, help="paired: the second model (a fine-tune run folder or checkpoint)")
    p.add_argument("--source", help="source (natural-image) dataset directory; paired: the images")
    p.add_argument("--reports", nargs="+", type=Path, default=[],
                   help="saved report JSONs to re-plan and redraw instead of measuring (no model is run)")
    p.add_argument("--target", nargs="+", default=[], help="domain: one or more target dataset directories")
    add_config_flags(p, AnalysisConfig, ["tokens"])
    p.add_argument("--no-floor", action="store_true", help="domain: skip the same-domain floor (not recommended)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="folder for the report JSONs and the PNG")
    p.add_argument("--seeds", type=int, default=5, help="number of seeds (image subsets); the project's seeds first")
    add_config_flags(p, AnalysisConfig, ["n_images", "tokens_per_image", "batch_size"])
    p.add_argument("--plan", default="regimes", help="rank strategy planned per target and shown beside the table "
                   "(or 'none')")
    p.add_argument("--device", default="cpu", help="torch device of the model")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def run(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status (2 for an error the user can fix)."""
    args = build_parser().parse_args(argv)
    from backend.analysis.allocation import STRATEGIES, plan_ranks
    from backend.analysis.layer_shift import analyze_layers
    from backend.analysis.plot import ascii_plot, format_table, save_png

    if args.plan != "none" and args.plan not in STRATEGIES:
        print(f"error: --plan must be one of {', '.join(STRATEGIES)} or none, got {args.plan!r}", file=sys.stderr)
        return 2
    if not args.reports and not args.source:
        print("error: give --source (and --target) to measure, or --reports <json> ... to re-plan saved ones",
              file=sys.stderr)
        return 2
    if args.reports:
        return _replan(args, plan_ranks, format_table, ascii_plot, save_png)
    if args.measure == "domain" and (not args.target or args.other):
        print("error: --measure domain needs --target <dataset> [...] (and no --other)", file=sys.stderr)
        return 2
    if args.measure == "paired" and (args.target or not args.other):
        print("error: --measure paired needs --other <run dir or checkpoint> and the images as --source, no --target",
              file=sys.stderr)
        return 2
    try:
        model = load_model(args.model, device=args.device)
        other = load_model(args.other, device=args.device) if args.other else None
        reports, source_cache = [], {}
        base = _identity(args.model)  # hashes the weights file: once, not per target
        for target in (args.target or [None]):
            report = analyze_layers(model, args.source, target, measure=args.measure, other=other,
                                    n_images=args.n_images, seeds=args.seeds, tokens_per_image=args.tokens_per_image,
                                    batch_size=args.batch_size, tokens=args.tokens, floor=not args.no_floor,
                                    progress=_bar(Path(target or args.source).name, args.no_progress),
                                    source_cache=source_cache if args.measure == "domain" else None)
            if base is not None:  # which weights: a report of other weights is stale, never mixed in
                report = dataclasses.replace(report, config={**report.config, "base": base})
            name = Path(target).name if target else f"paired-{report.target}"
            path = args.out / f"{_slug(report.model)}__{_slug(Path(args.source).name)}__{_slug(name)}.json"
            report.save(path)
            print(f"wrote {path} ({report.seconds:.1f} s)")
            for w in report.warnings:
                print(f"WARNING: {w}", file=sys.stderr)
            reports.append(report)
        plans = []
        if args.plan != "none" and args.measure == "domain":
            for report in reports:
                plan = plan_ranks(report, args.plan, shapes=model)
                plans.append(plan)
                plan_path = plan.save(args.out / "plans" / f"{_slug(report.model)}__{_slug(Path(args.source).name)}__"
                                      f"{_slug(report.target_name)}__{args.plan}.json")
                print(f"wrote {plan_path}: {plan.method} (use it with: python -m backend.training --method repsam "
                      f"--ranks {plan_path})")
        one = plans[0] if len(plans) == 1 else None
        print(format_table(reports, plan=one))
        if len(plans) > 1:
            for report, plan in zip(reports, plans):
                print(f"plan {plan.strategy} for {report.target_name}: ranks {[plan.ranks[i] for i in sorted(plan.ranks)]}"
                      f"; {plan.method}; {plan.trainable_params:,} trainable LoRA parameters (budget {plan.budget:,})")
        print(ascii_plot(reports))
        png = save_png(reports, args.out / f"{_slug(reports[0].model)}__{_slug(Path(args.source).name)}"
                       f"{'' if args.measure == 'domain' else '__paired'}.png",
                       plan=one)
        print(f"wrote {png}" if png is not None else "note: matplotlib is not installed, so no PNG was written "
              "(pip install matplotlib); the ASCII plot above shows the same values")
    except RepSAMError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(run())

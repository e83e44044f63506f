"""Command line: per-block domain CKA between a source dataset and one or more target datasets.

    python -m backend.analysis --model sam-tiny --source datasets/synth/natural \
        --target datasets/synth/transparent datasets/synth/clutter --seeds 5 --n-images 40 --out bench/results/cka/

Writes one report JSON per target and one combined PNG (or an ASCII plot when matplotlib is missing), and prints
the per-layer table with the rank plan it implies. `--model random:sam-tiny` analyses a random-init model and
labels it so.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Sequence
from pathlib import Path

from backend.errors import ModelError, RepSAMError

DEFAULT_OUT = Path("sessions") / "analysis"


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "-", text).strip("-") or "x"


def load_model(name: str, *, device: str = "cpu"):
    """`random:<name>` -> a random-init registry model; `<name>` -> the embedded pretrained weights."""
    from backend.models.registry import build_model, model_spec

    if name.startswith("random:"):
        model_spec(name.removeprefix("random:"))
        return build_model(name.removeprefix("random:"), device=device)
    model_spec(name)
    from backend.models.embedded import load_embedded

    try:
        return load_embedded(name, device=device)
    except RepSAMError as e:
        raise ModelError(f"cannot load pretrained {name!r}: {e}. Use --model random:{name} for a random-init "
                         "model (labelled as such in the report)") from e


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m backend.analysis", description=__doc__.split("\n\n")[0])
    p.add_argument("--model", default="sam-tiny", help="registry name (pretrained) or random:<name>")
    p.add_argument("--source", required=True, help="source (natural-image) dataset directory")
    p.add_argument("--target", required=True, nargs="+", help="one or more target dataset directories")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="folder for the report JSONs and the PNG")
    p.add_argument("--seeds", type=int, default=5, help="number of seeds (image subsets); the project's seeds first")
    p.add_argument("--n-images", type=int, default=40, help="images per seed subset and dataset")
    p.add_argument("--tokens-per-image", type=int, default=None, help="tokens kept per image and block (all if unset)")
    p.add_argument("--batch-size", type=int, default=8, help="images per forward pass")
    p.add_argument("--plan", default="regimes", help="rank strategy to show beside the table, planned from the mean similarity over the targets "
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
    try:
        model = load_model(args.model, device=args.device)
        reports = []
        for target in args.target:
            bar = None
            if not args.no_progress:
                from tqdm import tqdm

                bar = tqdm(total=0, desc=f"{Path(target).name}", unit="img", file=sys.stderr, leave=False)

            def progress(done: int, total: int, bar=bar) -> None:
                if bar is not None:
                    bar.total = total
                    bar.n = done
                    bar.refresh()

            report = analyze_layers(model, args.source, target, measure="domain", n_images=args.n_images,
                                    seeds=args.seeds, tokens_per_image=args.tokens_per_image,
                                    batch_size=args.batch_size, progress=progress)
            if bar is not None:
                bar.close()
            path = args.out / f"{_slug(report.model)}__{_slug(Path(args.source).name)}__{_slug(Path(target).name)}.json"
            report.save(path)
            print(f"wrote {path} ({report.seconds:.1f} s)")
            reports.append(report)
        plan = None
        if args.plan != "none":
            mean = {i: sum(r.layers[i].value for r in reports) / len(reports) for i in range(len(reports[0].layers))}
            plan = plan_ranks(mean, args.plan, shapes=model)
            plan_path = plan.save(args.out / "plans" / f"{_slug(reports[0].model)}__{_slug(Path(args.source).name)}__{args.plan}.json")
            print(f"wrote {plan_path} (use it with: python -m backend.training --method repsam --ranks {plan_path})")
        print(format_table(reports, plan=plan))
        print(ascii_plot(reports))
        png = save_png(reports, args.out / f"{_slug(reports[0].model)}__{_slug(Path(args.source).name)}.png",
                       plan=plan)
        print(f"wrote {png}" if png is not None else "note: matplotlib is not installed, so no PNG was written "
              "(pip install matplotlib); the ASCII plot above shows the same values")
    except RepSAMError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(run())

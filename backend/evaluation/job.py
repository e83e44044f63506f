"""The `evaluate` job kind: a dataset-level evaluation written into <workspace>/evaluations/<name>/."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from backend.evaluation.config import EvaluateJobConfig, EvaluationConfig
from backend.models.confine import SHIPPED_WEIGHTS as SHIPPED
from backend.models.confine import confine_model, model_roots

__all__ = ["evaluations_dir", "run_evaluate", "SHIPPED"]


def evaluations_dir(workspace: str | Path) -> Path:
    """Where the evaluations of a workspace live."""
    return Path(workspace) / "evaluations"


def run_evaluate(config: EvaluateJobConfig, ctx) -> dict[str, Any]:
    """Run (or resume, after a retry) the evaluation with progress; returns its per-model means."""
    from backend.evaluation.runner import evaluate_dataset

    # every path is checked before anything is written: the dataset under the worker's data roots, each model a
    # registry name or a path under the workspace / shipped weights / the worker's model roots, the output folder
    # a plain name inside <workspace>/evaluations
    dataset = ctx.dataset_path(config.dataset)
    roots = model_roots(ctx.workspace, ctx.model_roots)
    models = tuple(confine_model(m, roots) for m in config.models)
    name = config.name or re.sub(r"[^A-Za-z0-9._=+-]+", "-", f"{dataset.name}-{config.split or 'all'}").strip("-.")
    out = ctx.output_path("evaluations", name)
    cfg = EvaluationConfig(models=models, dataset=str(dataset), split=config.split, prompt=config.prompt,
                           min_area_px=config.min_area_px, max_frames=config.max_frames, out=str(out),
                           labels=config.labels or config.models, max_clicks=config.max_clicks)

    def progress(done: int, total: int, message: str) -> None:
        ctx.progress(done / max(total, 1), step=done, message=message)

    from backend.models.cache import EmbeddingCache

    # the studio's on-disk embedding cache of this workspace: frames it already embedded are not recomputed
    cache = EmbeddingCache(32, disk_dir=Path(ctx.workspace) / "cache" / "embeddings")
    summary = evaluate_dataset(cfg, progress=progress, should_stop=ctx.cancelled, cache=cache)
    for f in ("instances.jsonl", "summary.json"):
        ctx.add_artifact(out / f)
    return {"evaluation": str(out.relative_to(ctx.workspace)), "complete": summary["complete"],
            "overall": summary["overall"]}

"""The `cka` job kind: a layer-wise domain-similarity analysis written as a report into the workspace."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from backend.analysis.job_config import CkaJobConfig

__all__ = ["run_cka", "report_dir"]


def report_dir(workspace: Path) -> Path:
    """Where CKA reports of a workspace live."""
    return Path(workspace) / "analysis"


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._=+-]+", "-", text).strip("-.")[:120] or "x"


def run_cka(config: CkaJobConfig, ctx) -> dict[str, Any]:
    """Run the analysis with progress, save `<workspace>/analysis/<name>.json`, return its summary."""
    from backend.analysis.layer_shift import analyze_layers
    from backend.models.confine import confine_model, model_roots
    from backend.models.loading import load_model

    # every path is checked before anything is read or written: datasets under the worker's data roots, models
    # registry names or paths under the workspace / shipped weights / model roots, the report a plain name
    source = ctx.dataset_path(config.source, what="source dataset")
    paired = config.measure == "paired"
    target = None if paired else ctx.dataset_path(config.target, what="target dataset")
    roots = model_roots(ctx.workspace, ctx.model_roots)
    model_name = confine_model(config.model, roots)
    other = Path(confine_model(config.other, roots, what="run to compare")) if paired else None
    default = _slug(f"{Path(config.model).name}__{source.name}__" + (f"paired-{other.name}" if paired else target.name))
    out = ctx.output_path("analysis", config.name or default, ".json")
    ctx.progress(0.0, message=f"loading {config.model}")
    model = load_model(model_name)
    other_model = load_model(other) if paired else None

    def progress(done: int, total: int) -> None:
        ctx.progress(done / max(total, 1), step=done, message=f"{done}/{total} images")

    report = analyze_layers(model, source, target, measure=config.measure, other=other_model,
                            n_images=config.n_images, seeds=config.seeds, tokens_per_image=config.tokens_per_image,
                            tokens=config.tokens, floor=config.floor, progress=progress)
    report.save(out)
    ctx.add_artifact(out)
    values = [layer.value for layer in report.layers]
    return {"report": str(out.relative_to(ctx.workspace)), "layers": len(values),
            "min": min(values), "max": max(values), "measure": report.measure,
            "shifted": report.shifted_layers() if report.has_floor else None, "warnings": list(report.warnings)}

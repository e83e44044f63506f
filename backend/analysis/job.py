"""The `cka` job kind: a layer-wise domain-similarity analysis written as a report into the workspace."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from backend.analysis.job_config import CkaJobConfig
from backend.paths import resolve_inside

__all__ = ["run_cka", "report_dir"]


def report_dir(workspace: Path) -> Path:
    """Where CKA reports of a workspace live."""
    return Path(workspace) / "analysis"


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "-", text).strip("-") or "x"


def run_cka(config: CkaJobConfig, ctx) -> dict[str, Any]:
    """Run the analysis with progress, save `<workspace>/analysis/<name>.json`, return its summary."""
    from backend.analysis.layer_shift import analyze_layers
    from backend.models.loading import load_model

    root = Path(config.data_root)
    source = resolve_inside(config.source, [root], what="source dataset")
    paired = config.measure == "paired"
    target = None if paired else resolve_inside(config.target, [root], what="target dataset")
    shipped = Path(__file__).resolve().parents[1] / "models" / "weights"  # adapters shipped with the repo
    other = resolve_inside(config.other, [Path(ctx.workspace), shipped], what="run to compare") if paired else None
    ctx.progress(0.0, message=f"loading {config.model}")
    model = load_model(config.model)
    other_model = load_model(other) if paired else None

    def progress(done: int, total: int) -> None:
        ctx.progress(done / max(total, 1), step=done, message=f"{done}/{total} images")

    report = analyze_layers(model, source, target, measure=config.measure, other=other_model,
                            n_images=config.n_images, seeds=config.seeds, tokens_per_image=config.tokens_per_image,
                            tokens=config.tokens, floor=config.floor, progress=progress)
    name = config.name or _slug(f"{config.model}__{source.name}__" +
                                (f"paired-{other.name}" if paired else target.name))
    out = report_dir(ctx.workspace) / f"{name}.json"
    report.save(out)
    ctx.add_artifact(out)
    values = [layer.value for layer in report.layers]
    return {"report": str(out.relative_to(ctx.workspace)), "layers": len(values),
            "min": min(values), "max": max(values), "measure": report.measure,
            "shifted": report.shifted_layers() if report.has_floor else None, "warnings": list(report.warnings)}

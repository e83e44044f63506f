"""The `grasp_eval` job kind: a grasping evaluation launched from the studio's Jobs tab.

Registration (backend/jobs/kinds.py):
    JobKind("grasp_eval", "backend.grasping.config:GraspEvalConfig", "backend.grasping.job:run",
            "grasping evaluation in simulation: success / collision / slip per segmentation model", resumable=True)

Results go to `<run_dir>/grasping/` (trials.jsonl, grasping.json, grasping.md) and are recorded as the job's
artifacts; `config.out` is for the command line only. A retried job resumes from trials.jsonl; cancelling stops
between trials.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from backend.grasping.config import GraspEvalConfig

__all__ = ["run"]


def run(config: GraspEvalConfig, ctx: Any) -> dict[str, Any]:
    """Run function of the job kind: `run(config, ctx) -> JSON-able result` (see backend.jobs.kinds)."""
    from backend.grasping.runner import run_evaluation

    from backend.grasping.sharded import check_models

    check_models(config.models, ctx)  # before anything is loaded or written
    out = Path(ctx.run_dir) / "grasping"
    ctx.log(f"grasping evaluation: {', '.join(config.models)} on {config.scenario}, seeds {list(config.seeds)}, "
            f"{config.trials} trials, {config.workers} worker(s) -> {out}")

    def progress(done: int, total: int, msg: str) -> None:
        ctx.progress(done / max(total, 1), step=done, message=msg)

    report = run_evaluation(config, out_dir=out, progress=progress, show_bar=False, should_stop=ctx.cancelled)
    for name in ("grasping.json", "grasping.md", "trials.jsonl"):
        ctx.add_artifact(out / name)
    ctx.raise_if_cancelled()
    return {"scenario": report.scenario, "complete": report.complete, "baseline": report.baseline,
            "success": {r.model: r.mean["success"] for r in report.rows}, "out": str(out)}

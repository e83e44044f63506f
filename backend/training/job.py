"""The "finetune" job kind's run function (registered in backend.jobs.kinds by its dotted path):

    JobKind("finetune", "backend.training.config:FinetuneConfig", "backend.training.job:run_finetune", resumable=True)

The run folder lives in the job's workspace (<workspace>/runs/<run_name>/), so a retried or re-queued job
resumes from the run's own checkpoint. Cancelling stops after the current step, writes a checkpoint, and then
raises the queue's `Cancelled`.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from backend.errors import Cancelled
from backend.models.confine import model_roots
from backend.paths import resolve_inside
from backend.training.config import FinetuneConfig
from backend.training.trainer import finetune

__all__ = ["run_finetune"]


def run_finetune(config: FinetuneConfig, ctx) -> dict[str, Any]:
    """Run `config` as a job: progress / loss metric / log to `ctx`, artifacts = the run folder's files.

    Args:
        config: the run (its `workspace` is replaced by the job's workspace).
        ctx: the job's `backend.jobs.context.JobContext`.

    Returns: JSON-serialisable summary: run_dir (relative to the workspace), steps, trainable counts, overall scores.
    """
    # what the run reads is confined before anything is written: the dataset to the worker's data roots (or the
    # workspace, where exported annotation sessions live), a weights file to the model roots; the run folder is a
    # plain name (FinetuneConfig.run_name) inside this job's workspace
    cfg = replace(config, workspace=str(ctx.workspace))
    if cfg.dataset != "toy" and not cfg.dataset.startswith("toy:"):
        cfg = replace(cfg, dataset=str(ctx.dataset_path(cfg.dataset, with_workspace=True)))
    if cfg.weights not in ("embedded", "random"):
        cfg = replace(cfg, weights=str(resolve_inside(cfg.weights, model_roots(ctx.workspace, ctx.model_roots),
                                                      what="weights file")))

    def progress(ev) -> bool:
        if ctx.cancelled():
            return False  # finetune checkpoints, then we raise Cancelled below
        try:
            if ev.phase == "train":
                ctx.metric("loss", ev.loss, step=ev.step)
                eta = f", eta {ev.eta_s:.0f} s" if ev.eta_s is not None else ""
                ctx.progress(min(ev.step / max(ev.total, 1), 1.0) * 0.95, step=ev.step,
                             message=f"step {ev.step}/{ev.total} loss {ev.loss:.4f} lr {ev.lr:.2e}{eta}")
            else:
                ctx.progress(0.95 if ev.phase == "evaluate" else 1.0, step=ev.step, message=ev.phase)
        except Cancelled:
            return False  # let finetune write its checkpoint first
        return True

    ctx.log(f"finetune {cfg.resolved_run_name}: {cfg.adapter.method}, depth {'on' if cfg.depth.enabled else 'off'}, "
            f"dataset {cfg.dataset}")
    res = finetune(cfg, progress=progress)
    if not res.completed:
        ctx.log(f"stopped at step {res.steps_done}/{res.total_steps}; checkpoint written, resubmit to continue")
        ctx.raise_if_cancelled()
    for f in sorted(res.run_dir.rglob("*")):
        if f.is_file() and f.name != "checkpoint.pt":
            ctx.add_artifact(f)
    overall = res.metrics.get("eval", {}).get("overall", {})
    return {"run_dir": res.run_dir.resolve().relative_to(ctx.workspace).as_posix(), "steps": res.steps_done,
            "trainable": res.trainable, "point": overall.get("point"), "box": overall.get("box"),
            "final_loss": res.final_loss}

"""The `experiment_cell` job kind's run function: one suite cell, resumable, on the device it names.

    JobKind("experiment_cell", "backend.training.cell_config:ExperimentCellConfig",
            "backend.training.cell_job:run_experiment_cell", resumable=True)

The cell trains in `<out>/work/runs/<cell>/` (stable across attempts), so a re-queued attempt resumes from that
run's checkpoint; its JSON lands in `<out>/cells/` atomically when it finishes, and a cell whose JSON is already
current is not run again. Cancelling stops after the current step, writes a checkpoint, then raises `Cancelled`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from backend.errors import Cancelled
from backend.models.methods import get_method
from backend.training.cell_config import ExperimentCellConfig, suite_from_dict

__all__ = ["DeviceSettings", "device_settings", "run_experiment_cell", "run_experiment_plans", "run_experiment_lr"]


@dataclass(frozen=True)
class DeviceSettings:
    """How a cell uses its device: the torch device, bf16 autocast and pinned host memory (both CUDA only)."""

    device: str  # the torch device string the cell runs on
    autocast_bf16: bool  # training steps under torch.autocast("cuda", bfloat16) (FinetuneConfig.bf16 on CUDA)
    pin_memory: bool  # batches are copied from pinned host memory (non-blocking) to the device


def device_settings(device: str | None, *, cuda_available: bool | None = None) -> DeviceSettings:
    """The settings a cell runs with on `device` (None: cuda when available, else cpu).

    Args:
        device: "cpu", "cuda", "cuda:<n>", "mps" or None.
        cuda_available: override torch.cuda.is_available() (tests of the plumbing on a CPU machine).
    """
    if cuda_available is None:
        import torch

        cuda_available = torch.cuda.is_available()
    dev = device or ("cuda" if cuda_available else "cpu")
    cuda = dev.startswith("cuda")
    return DeviceSettings(device=dev, autocast_bf16=cuda, pin_memory=cuda)


def _require_device(device: str, what: str) -> None:
    """ConfigError when `what` (a cell, a CKA plans or lr job) asks for CUDA on a node without it."""
    if device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            from backend.errors import ConfigError

            raise ConfigError(f"{what} asks for device {device!r} but this node has no CUDA; submit with --device "
                              "cpu or run it on a GPU node")


def _trainer_progress(ctx, label: str):
    """The trainer's progress callback for a job: the loss as a metric, progress to 90 % while training (then
    evaluate, done), and False (stop after a checkpoint) once the job is cancelled."""

    def progress(ev) -> bool:
        if ctx.cancelled():
            return False
        try:
            if ev.phase == "train":
                ctx.metric("loss", ev.loss, step=ev.step)
                ctx.progress(min(ev.step / max(ev.total, 1), 1.0) * 0.9, step=ev.step,
                             message=f"{label}: step {ev.step}/{ev.total}")
            else:
                ctx.progress(0.9 if ev.phase == "evaluate" else 0.99, step=ev.step, message=ev.phase)
        except Cancelled:
            return False
        return True

    return progress


def _confined(config, ctx) -> tuple[Path, Path | None]:
    """(suite folder, data root) of an experiment job, checked against the worker's roots (`--out-root`,
    `--data-root`; the suite driver starts its workers with the suite's) before anything is read or written."""
    out = ctx.out_dir(config.out)
    return out, (ctx.dataset_path(config.data_root, what="suite data root") if config.data_root else None)


def run_experiment_cell(config: ExperimentCellConfig, ctx) -> dict[str, Any]:
    """Run (or resume, or skip when current) one cell; progress and the loss go to `ctx`.

    Returns: JSON summary: variant, domain, seed, ran (False: its JSON was already current), cell (its JSON path),
    point mIoU, seconds, the device settings used.
    """
    from backend.training.experiments import run_cell, suite_rows

    out, data_root = _confined(config, ctx)
    suite = suite_from_dict(config.suite)
    rows = {v.label: v for v in suite_rows(suite)}
    variant = rows[config.variant]
    dev = device_settings(config.device)
    _require_device(dev.device, f"cell {config.variant} / {config.domain} / seed {config.seed}")
    ctx.log(f"cell {config.variant} / {config.domain} / seed {config.seed} of suite {suite.name} on {dev.device} "
            f"(bf16 autocast {'on' if dev.autocast_bf16 else 'off'}, pinned memory {'on' if dev.pin_memory else 'off'}), "
            f"attempt {ctx.attempt}")

    progress = _trainer_progress(ctx, f"{config.variant} / {config.domain} / s{config.seed}")
    rec = run_cell(suite, variant, config.domain, config.seed, out=out, data_root=data_root, base_id=config.base,
                   threads=config.threads, device=dev.device, keep_runs=config.keep_runs, progress=progress)
    if not rec["completed"]:
        ctx.log(f"stopped at step {rec['steps']}; checkpoint written, the cell resumes when run again")
        ctx.raise_if_cancelled()
        raise Cancelled("cell stopped before it finished")
    if rec["ran"]:
        ctx.log(f"cell written: {config.variant} / {config.domain} / seed {config.seed} "
                f"point mIoU {rec['eval']['overall']['point']['miou']:.4f} in {rec['seconds']} s")
    else:
        ctx.log("cell already current (made on these weights with this adapter): not run again")
    return {"variant": config.variant, "domain": config.domain, "seed": config.seed, "ran": rec["ran"],
            "point_miou": rec["eval"]["overall"]["point"]["miou"], "seconds": rec.get("seconds"),
            "device": dev.device, "autocast_bf16": dev.autocast_bf16, "pin_memory": dev.pin_memory}


def run_experiment_plans(config, ctx) -> dict[str, Any]:
    """Run function of `experiment_plans`: one domain's CKA plans into `<out>/cka/<domain>.json` (cached per base)."""
    from backend.training.suite import _domain_data, domain_plans, suite_rows

    suite = suite_from_dict(config.suite)
    if config.threads:
        import torch

        torch.set_num_threads(config.threads)
    rows = suite_rows(suite)
    ctx.progress(0.0, message=f"CKA plans of {config.domain} ({suite.cka_images} images, {suite.model}, "
                              f"{config.device or 'cpu'})")
    dev = config.device or "cpu"
    _require_device(dev, f"the CKA plans of {config.domain}")
    out, data_root = _confined(config, ctx)
    plans = domain_plans(suite, config.domain, _domain_data(config.domain, data_root), out,
                         {r.strategy for r in rows if get_method(r.method).rank_plan}, base_id=config.base, device=dev)
    ctx.log(f"plans of {config.domain}: regimes {plans['plans']['regimes']}, encoder budget {plans['budget']:,}")
    return {"domain": config.domain, "budget": plans["budget"], "shifted": plans["shifted"]}


def run_experiment_lr(config, ctx) -> dict[str, Any]:
    """Run function of `experiment_lr`: one lr-stage trial (resumable), its JSON into <out>/lr/."""
    from backend.training.study import LrTrial, run_lr_trial

    out, data_root = _confined(config, ctx)
    suite = suite_from_dict(config.suite)
    trial = LrTrial(config.method, config.domain, float(config.lr), config.control_lr, config.seed)
    dev = device_settings(config.device)
    _require_device(dev.device, f"lr trial {trial.method} / {trial.domain} / lr {trial.lr:g}")
    ctx.log(f"lr trial {trial.method} / {trial.domain} / lr {trial.lr:g} (decoder at "
            f"{'its own rate' if trial.control_lr is None else f'{trial.control_lr:g}'}) on {dev.device}, "
            f"attempt {ctx.attempt}")

    progress = _trainer_progress(ctx, f"lr {trial.method} / {trial.domain} / {trial.lr:g}")
    rec = run_lr_trial(suite, trial, out=out, data_root=data_root, base_id=config.base, threads=config.threads, device=dev.device, progress=progress,
                       log=ctx.log)
    if rec is None:
        ctx.raise_if_cancelled()
        raise Cancelled("lr trial stopped before it finished")
    return {"method": trial.method, "domain": trial.domain, "lr": trial.lr, "val_point_miou": rec["val_point_miou"]}

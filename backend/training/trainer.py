"""The fine-tuning loop: AdamW with warmup + cosine, gradient accumulation, several prompts per image through
one image embedding, corrective clicks, bf16 autocast on CUDA, atomic checkpoints and exact resume.

    result = finetune(FinetuneConfig(dataset="toy", adapter=AdapterConfig(method="lora")), progress=print)
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from backend.errors import ConfigError
from backend.models.methods import get_method
from backend.models.identity import base_identity
from backend.training import run as runio
from backend.training.checkpoint import load_checkpoint, save_checkpoint
from backend.training.config import FinetuneConfig, config_differences
from backend.training.data import batch_indices, load_frames, make_batch, prepare_frame, steps_for_epochs
from backend.training.evaluator import evaluate
from backend.training.losses import segmentation_loss
from backend.training.model import AdaptedSAM, build_adapted
from backend.training.prompt_loss import prompted_loss
from backend.training.schedule import lr_at

__all__ = ["ProgressEvent", "RunResult", "training_loss", "finetune", "validation_eval"]


@dataclass(frozen=True)
class ProgressEvent:
    """One training step done (or a phase change). `eta_s` is None until a step has been timed."""

    step: int
    total: int
    loss: float
    lr: float
    elapsed_s: float
    eta_s: float | None
    phase: str = "train"  # train | evaluate | done


ProgressFn = Callable[[ProgressEvent], Any]  # return False to stop (a checkpoint is written first)


@dataclass
class RunResult:
    """What `finetune` returns: where the run lives, how far it got, and its evaluation."""

    run_dir: Path
    config: FinetuneConfig
    steps_done: int
    total_steps: int
    completed: bool
    metrics: dict[str, Any] = field(default_factory=dict)
    trainable: dict[str, int] = field(default_factory=dict)
    final_loss: float | None = None


def training_loss(model: AdaptedSAM, batch: dict[str, torch.Tensor], cfg: FinetuneConfig,
                  rng: np.random.Generator) -> tuple[torch.Tensor, dict[str, float]]:
    """Loss of one micro-batch: `prompted_loss` (points with 3-mask min-loss, boxes, IoU head, an optional
    corrective-click round) with the edge-aware segmentation loss, plus the method's own term (`Method.extra_loss`:
    AdaLoRA's orthogonal regulariser).

    Args:
        batch: `make_batch` output (tensors on the model's device).
        rng: draws the corrective clicks and whether this step has a correction round.
    """
    lc = cfg.loss
    P = batch["points"].shape[1]
    emb = model.embed(batch["image"], batch["depth"] if model.uses_depth else None)
    total, stats = prompted_loss(
        model.decode, emb, batch, n_box=int(round(P * cfg.prompts.box_fraction)),
        mask_loss=functools.partial(segmentation_loss, edge_weight=lc.edge_weight, band_px=lc.band_px),
        iou_weight=lc.iou_weight, correction_prob=cfg.prompts.correction_prob, rng=rng)
    extra = get_method(cfg.adapter.method).extra_loss(model.sam, cfg.adapter)
    if extra is not None:
        term, more = extra
        total = total + term.to(total.device)
        stats.update(more)
        stats["loss"] = float(total.detach())
    return total, stats


def _resume_state(model: AdaptedSAM) -> dict[str, torch.Tensor]:
    """Trainable weights + AdaLoRA's non-trainable adapter state (rank masks) — what a checkpoint must hold (the
    method's other state: `Method.checkpoint_state`)."""
    out = {n: p.detach().cpu().clone() for n, p in model.named_parameters()
           if p.requires_grad or "ranknum" in n or "lora_" in n}
    return out


def validation_eval(model: AdaptedSAM, cfg: FinetuneConfig, *, device: str | torch.device | None = None):
    """The run's end-of-training evaluation (metrics.json "eval"): `model` on `cfg.val_split` of its dataset."""
    val = load_frames(cfg.dataset, split=cfg.val_split, fmt=cfg.fmt, max_frames=cfg.max_val_frames)
    return evaluate(model, val, name=Path(cfg.dataset).name or cfg.dataset, device=device)


def _optimizer(model: torch.nn.Module, cfg: FinetuneConfig) -> torch.optim.Optimizer | None:
    """AdamW over the trainable weights: one group at `cfg.lr`, or, with `cfg.decoder_lr`, the mask decoder's
    weights in a second group whose lr is scaled by decoder_lr / lr (the schedule multiplies both alike)."""
    named = [(n, p) for n, p in model.named_parameters() if p.requires_grad]
    if not named:
        return None
    if cfg.decoder_lr is None or cfg.decoder_lr == cfg.lr:
        return torch.optim.AdamW([p for _, p in named], lr=cfg.lr, weight_decay=cfg.weight_decay)
    dec = [p for n, p in named if "mask_decoder" in n]
    rest = [p for n, p in named if "mask_decoder" not in n]
    groups = [{"params": rest, "lr_scale": 1.0}, {"params": dec, "lr_scale": cfg.decoder_lr / cfg.lr}]
    return torch.optim.AdamW([g for g in groups if g["params"]], lr=cfg.lr, weight_decay=cfg.weight_decay)


def finetune(config: FinetuneConfig, *, progress: ProgressFn | None = None, device: str | torch.device | None = None,
             threads: int | None = None, evaluate_at_end: bool = True) -> RunResult:
    """Train (or resume) the run of `config` in <workspace>/runs/<run_name>/ and evaluate it on `val_split`.

    Args:
        config: the run (saved as config.json; a checkpoint of a different config in the same folder is refused).
        progress: called after every step with a ProgressEvent; returning False stops the run after writing
            a checkpoint (call finetune again with the same config to continue exactly where it stopped).
        device: "cpu", "cuda", ... (default: cuda when available).
        threads: torch CPU threads (None = leave as is).
        evaluate_at_end: evaluate on val_split once training completes (metrics.json).

    Returns: RunResult (completed=False when stopped by `progress`).
    """
    if threads:
        torch.set_num_threads(threads)
    dev = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    cfg = config
    paths = runio.run_paths(cfg)
    frames = load_frames(cfg.dataset, split=cfg.train_split, fmt=cfg.fmt, max_frames=cfg.max_train_frames)
    total = cfg.steps if cfg.epochs is None else steps_for_epochs(
        cfg.epochs, n_frames=len(frames), batch_images=cfg.batch_images, grad_accum=cfg.grad_accum)
    method = get_method(cfg.adapter.method)
    if not method.trains:
        total = 0
    model = build_adapted(cfg, total_steps=total).to(dev)
    S = model.image_size
    prepared = [prepare_frame(f, S, min_area_px=cfg.prompts.min_area_px, square=model.square_input) for f in frames]
    opt = _optimizer(model, cfg)
    params = [p for g in opt.param_groups for p in g["params"]] if opt is not None else []
    step, last_loss = 0, None
    ck = load_checkpoint(paths.checkpoint)
    base = base_identity(cfg.model, cfg.weights, cfg.image_size)
    if ck is not None:
        diffs = config_differences(FinetuneConfig.from_dict(ck.get("config") or {}), cfg)  # older files: defaults
        if diffs:
            raise ConfigError(f"{paths.root} already holds a checkpoint of a different config ({'; '.join(diffs)}); "
                              "choose another run_name or delete that folder to start over")
        if ck.get("base") != base:
            raise ConfigError(f"{paths.root} holds a checkpoint made on other base weights ({ck.get('base')}, now "
                              f"{base}: {cfg.weights!r} changed); choose another run_name or delete that folder")
        missing = set(_resume_state(model)) - set(ck["model"])
        if missing:
            raise ConfigError(f"{paths.checkpoint} lacks {sorted(missing)[:3]}: it was written by another version")
        model.load_state_dict(ck["model"], strict=False)
        if opt is not None and ck.get("optimizer"):
            opt.load_state_dict(ck["optimizer"])
        method.restore_state(model.sam, ck.get("adalora"), dev)
        step, last_loss = int(ck["step"]), ck.get("loss")
        runio.truncate_log(paths, step)
    else:
        paths.root.mkdir(parents=True, exist_ok=True)
        if paths.log.exists():
            paths.log.unlink()
    runio.write_config(paths, cfg)
    use_bf16 = cfg.bf16 and dev.type == "cuda"

    def checkpoint(at: int) -> None:
        save_checkpoint(paths.checkpoint, {"model": _resume_state(model), "optimizer": opt.state_dict() if opt else None,
                                      "step": at, "loss": last_loss, "config": cfg.to_dict(), "base": base,
                                      "adalora": method.checkpoint_state(model.sam)})

    model.train()
    t0, start = time.time(), step
    stopped = False
    curve_done = {int(r["step"]) for r in runio.read_curve(paths)}
    while step < total:
        lr = lr_at(step, lr=cfg.lr, warmup=cfg.warmup, total=total, min_lr_ratio=cfg.min_lr_ratio)
        for g in opt.param_groups:
            g["lr"] = lr * g.get("lr_scale", 1.0)
        stats_acc: dict[str, float] = {}
        for micro in range(cfg.grad_accum):
            rng = np.random.default_rng([cfg.seed, step, micro])
            idx = batch_indices(step, micro, n_frames=len(prepared), batch_images=cfg.batch_images,
                                grad_accum=cfg.grad_accum, seed=cfg.seed)
            batch = {k: (v.pin_memory().to(dev, non_blocking=True) if dev.type == "cuda" else v.to(dev))  # pinned on CUDA
                     for k, v in make_batch([prepared[i] for i in idx], cfg.prompts, rng).items()}
            with torch.autocast("cuda", dtype=torch.bfloat16, enabled=use_bf16):
                loss, stats = training_loss(model, batch, cfg, rng)
            (loss / cfg.grad_accum).backward()
            for k, v in stats.items():
                stats_acc[k] = stats_acc.get(k, 0.0) + v / cfg.grad_accum
        if cfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
        opt.step()
        method.after_step(model.sam, step)
        opt.zero_grad(set_to_none=True)
        step += 1
        last_loss = stats_acc["loss"]
        elapsed = time.time() - t0
        eta = elapsed / (step - start) * (total - step)
        if step % cfg.log_every == 0 or step == total:
            runio.append_log(paths, {"step": step, "lr": lr, "time": time.time(),
                                     **{k: round(v, 6) for k, v in stats_acc.items()}})
        if step in cfg.eval_at and step not in curve_done and cfg.val_split is not None:
            ev = validation_eval(model, cfg, device=dev).to_dict()
            for d in ev["datasets"].values():
                d.pop("per_instance", None)
            runio.append_curve(paths, {"step": step, "lr": lr, "loss": last_loss, "eval": ev})
            curve_done.add(step)
            model.train()
        want_stop = progress is not None and progress(ProgressEvent(step, total, last_loss, lr, elapsed, eta)) is False
        if step % cfg.ckpt_every == 0 or step == total or want_stop or step in cfg.eval_at:
            checkpoint(step)
        if want_stop:
            stopped = True
            break
    model.eval()
    result = RunResult(paths.root, cfg, step, total, completed=not stopped, trainable=model.trainable(),
                       final_loss=last_loss)
    if stopped:
        return result
    if total == 0:
        checkpoint(0)
    runio.save_outputs(paths, model, cfg)
    metrics: dict[str, Any] = {"method": cfg.adapter.method, "depth": cfg.depth.enabled, "steps": total,
                               "trainable": result.trainable, "final_loss": last_loss,
                               "train_seconds_this_session": round(time.time() - t0, 3)}
    if evaluate_at_end and cfg.val_split is not None:
        if progress is not None:
            progress(ProgressEvent(step, total, last_loss or 0.0, 0.0, time.time() - t0, None, "evaluate"))
        metrics["eval"] = validation_eval(model, cfg, device=dev).to_dict()
    runio.write_metrics(paths, metrics)
    result.metrics = metrics
    if progress is not None:
        progress(ProgressEvent(step, total, last_loss or 0.0, 0.0, time.time() - t0, 0.0, "done"))
    return result

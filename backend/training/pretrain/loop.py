"""The pretraining loop of `sam-tiny` and its command line:

    python -m backend.training.pretrain [--steps N] [--workspace sessions] [--eval-every 500] [--rewarm --lr 3e-4 --warmup 50]

A run can be cut off at any moment: a full checkpoint (weights, optimizer, step, curve, config) is written
atomically to <workspace>/pretrain/<model>/ every `ckpt_every` steps and the run resumes from it; without one it
starts from the shipped weights (whose card records their step) with a fresh optimizer. Whenever the held-out
metric `select_on` improves, the shipped weights and their card are replaced; an evaluation that does not beat
them is appended to the card's `not_kept` list.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from backend.errors import CheckpointError
from backend.models.embedded import embedded_metrics, save_embedded, weights_path
from backend.models.registry import build_model
from backend.models.resize import at_input_size
from backend.models.state_dict import load_state_into
from backend.training.checkpoint import load_checkpoint, save_checkpoint
from backend.training.pretrain.card import best_card, curve_stage, merge_curves, record_not_kept
from backend.training.pretrain.config import PretrainConfig
from backend.training.pretrain.evaluate import evaluate_heldout
from backend.training.pretrain.loss import training_loss
from backend.training.pretrain.stream import NaturalStream
from backend.training.schedule import lr_at

__all__ = ["pretrain", "checkpoint_path", "checkpoint_schedule", "main"]


def checkpoint_path(workspace: Path, model: str) -> Path:
    """<workspace>/pretrain/<model>/checkpoint.pt: the full resumable state of a pretraining run."""
    return Path(workspace) / "pretrain" / model / "checkpoint.pt"


def pretrain(cfg: PretrainConfig, *, workspace: Path, max_steps: int | None = None,
             max_minutes: float | None = None, threads: int | None = None, progress: bool = True,
             weights_root: Path | None = None, rewarm: bool = False) -> dict[str, Any]:
    """Run (or resume) pretraining until `cfg.steps`, `max_steps` more steps, or `max_minutes` elapse.

    Args:
        cfg: the recipe.
        workspace: where the full checkpoint and the loss log go (<workspace>/pretrain/<model>/).
        max_steps, max_minutes: stop earlier (a later call resumes).
        threads: torch threads of this process.
        progress: show a tqdm bar.
        weights_root: folder of the shipped weights and card (default: the repo's backend/models/weights).
        rewarm: start a new learning-rate cycle at the resumed step (warmup to `cfg.lr`, cosine to `cfg.steps`),
            keeping the weights, the optimizer state and the scene curriculum; the cycle's start is saved in the
            checkpoint, so a later resume (without `rewarm`) continues the same cycle.

    Returns: {"step": the step reached, "best": {select_on: best held-out value}, "curve": the learning curve}.
    """
    if threads:
        torch.set_num_threads(threads)
    ckpt_path = checkpoint_path(workspace, cfg.model)
    log_path = ckpt_path.with_name("log.jsonl")
    shipped = weights_path(cfg.model, root=weights_root)
    torch.manual_seed(cfg.seed)
    model = build_model(cfg.model)  # at the registry's input side, the side the shipped weights are kept at
    registry_px = model.repsam_spec.image_size
    card = embedded_metrics(cfg.model, root=weights_root) or {}
    step, warmup_from, lr_from = 0, 0, 0
    key = cfg.select_on
    best = (card.get("metrics") or {}).get(key, -1.0)
    curve = card.get("curve", [])
    ck = load_checkpoint(ckpt_path)
    if ck is None and shipped.exists() and card.get("step"):
        load_state_into(model, shipped)
        step = warmup_from = lr_from = int(card["step"])
        print(f"[pretrain] starting from the shipped weights at step {step} (fresh optimizer, re-warmup)")
    model = at_input_size(model, cfg.input_size).train()  # the same model when the sides agree
    if ck is not None:
        pe, want = ck["model"].get("vision_encoder.pos_embed"), model.vision_encoder.pos_embed
        if pe is not None and tuple(pe.shape) != tuple(want.shape):
            raise CheckpointError(
                f"{ckpt_path} was trained at {pe.shape[1] * model.repsam_spec.patch} px input, this run trains "
                f"{cfg.model} at {cfg.input_size} px: resume at its own side (PretrainConfig.image_size / "
                f"--image-size), or run `python scripts/resize_embedded.py --workspace {workspace}` to interpolate "
                "it (and the shipped weights) to the registry's side")
        model.load_state_dict(ck["model"])
        step, warmup_from, lr_from = int(ck["step"]), int(ck["warmup_from"]), int(ck["lr_from"])
        curve = merge_curves(ck["curve"], curve)
        print(f"[pretrain] resumed from {ckpt_path} at step {step}")
    if rewarm:
        if step >= cfg.steps:
            raise ValueError(f"rewarm at step {step} needs a schedule that ends later: pass --steps > {step}")
        lr_from = step
        print(f"[pretrain] new learning-rate cycle from step {step}: warmup to {cfg.lr:g}, cosine to step {cfg.steps}")
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=cfg.lr,
                            weight_decay=cfg.weight_decay)
    if ck is not None:
        opt.load_state_dict(ck["optimizer"])
    loader = torch.utils.data.DataLoader(NaturalStream(cfg, step, stage_from=warmup_from), batch_size=None,
                                         num_workers=1, prefetch_factor=4, persistent_workers=False)
    rng = np.random.default_rng([cfg.seed, 7, step])
    t0 = time.time()
    end = cfg.steps if max_steps is None else min(cfg.steps, step + max_steps)
    bar = tqdm(total=end, initial=step, desc=f"pretrain {cfg.model}", dynamic_ncols=True) if progress else None
    log_path.parent.mkdir(parents=True, exist_ok=True)
    ema: dict[str, float] = {}
    it = iter(loader)
    while step < end:
        if max_minutes is not None and (time.time() - t0) / 60 > max_minutes:
            break
        _, batch = next(it)
        lr = lr_at(step, lr=cfg.lr, warmup=cfg.warmup, total=cfg.steps, min_lr_ratio=cfg.min_lr_ratio, start=lr_from)
        for g in opt.param_groups:
            g["lr"] = lr
        loss, stats = training_loss(model, batch, cfg, rng)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        step += 1
        for k, v in stats.items():
            ema[k] = v if k not in ema else 0.98 * ema[k] + 0.02 * v
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{ema['loss']:.3f}", iou=f"{ema['iou_points']:.3f}", lr=f"{lr:.1e}")
        if step % 20 == 0:
            with open(log_path, "a") as f:
                f.write(json.dumps({"step": step, "lr": lr, "time": time.time(),
                                    **{k: round(v, 5) for k, v in ema.items()}}) + "\n")
        evaluated = step % cfg.eval_every == 0 or step == end
        if evaluated:
            m = evaluate_heldout(model, n_images=cfg.eval_images)
            curve.append({"step": step, "stage": curve_stage(cfg), "lr": lr, "input_px": model.repsam_spec.image_size,
                          **m})
            print(f"\n[pretrain] step {step}: held-out point mIoU {m['point_miou']:.3f} "
                  f"(best of 3 {m['point_best3_miou']:.3f}), box mIoU {m['box_miou']:.3f}; camera 640x480: point "
                  f"{m['camera_point_miou']:.3f}, box {m['camera_box_miou']:.3f}")
            if m[key] > best:
                best = m[key]
                save_embedded(at_input_size(model, registry_px),  # always at the registry's side
                              best_card(cfg, card=card, step=step, metrics=m, curve=curve, lr_from=lr_from,
                                        input_px=model.repsam_spec.image_size), root=weights_root)
                print(f"[pretrain] new best: weights written to {shipped}")
            elif shipped.exists():
                record_not_kept(cfg.model, curve[-1] | {"lr_cycle_from": lr_from, "lr_cycle_to": cfg.steps,
                                                        "peak_lr": cfg.lr, "warmup": cfg.warmup}, root=weights_root)
        if step % cfg.ckpt_every == 0 or evaluated or step == end:
            save_checkpoint(ckpt_path, {"model": model.state_dict(), "optimizer": opt.state_dict(), "step": step,
                                        "warmup_from": warmup_from, "lr_from": lr_from, "curve": curve,
                                        "config": asdict(cfg)})
    if bar is not None:
        bar.close()
    return {"step": step, "best": {key: best}, "curve": curve}


def checkpoint_schedule(ckpt_path: Path) -> dict[str, Any]:
    """`steps`, `lr` and `warmup` of the schedule a local checkpoint was written under ({} without a readable one)."""
    try:
        ck = load_checkpoint(ckpt_path)
    except CheckpointError as e:  # reported again, as an error, where pretrain() loads it
        print(f"[pretrain] could not read the schedule of {ckpt_path}: {e}")
        return {}
    conf = (ck or {}).get("config") or {}
    return {k: conf[k] for k in ("steps", "lr", "warmup") if k in conf}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m backend.training.pretrain", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workspace", type=Path, default=Path("sessions"), help="where checkpoints and logs go")
    ap.add_argument("--steps", type=int, default=None,
                    help="total steps of the schedule (default: the local checkpoint's, else 12000)")
    ap.add_argument("--max-steps", type=int, default=None, help="stop after this many more steps")
    ap.add_argument("--max-minutes", type=float, default=None, help="stop after this many minutes")
    ap.add_argument("--eval-every", type=int, default=None)
    ap.add_argument("--threads", type=int, default=None, help="torch threads for the training process")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--lr", type=float, default=None, help="peak learning rate (default 4e-4)")
    ap.add_argument("--warmup", type=int, default=None, help="linear warmup steps of the cycle (default 300)")
    ap.add_argument("--image-size", type=int, default=None,
                    help="input side in px to train at (default: the registry's; position embeddings interpolated, "
                         "the shipped weights written back at the registry's side)")
    ap.add_argument("--rewarm", action="store_true",
                    help="start a new warmup + cosine cycle at the resumed step, up to --steps (which must be later)")
    a = ap.parse_args(argv)
    base = PretrainConfig()
    saved = checkpoint_schedule(checkpoint_path(a.workspace, base.model))
    try:  # replace() re-runs __post_init__, so the options get the config's own validation
        cfg = replace(base, steps=a.steps or saved.get("steps", base.steps),  # a resume keeps its schedule
                      lr=a.lr or saved.get("lr", base.lr),
                      warmup=a.warmup if a.warmup is not None else saved.get("warmup", base.warmup),
                      eval_every=a.eval_every or base.eval_every, image_size=a.image_size)
    except ValueError as e:
        ap.error(str(e))
    out = pretrain(cfg, workspace=a.workspace, max_steps=a.max_steps, max_minutes=a.max_minutes,
                   threads=a.threads, progress=not a.no_progress, rewarm=a.rewarm)
    print(json.dumps({k: v for k, v in out.items() if k != "curve"}))

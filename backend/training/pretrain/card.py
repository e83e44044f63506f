"""The card of the shipped sam-tiny weights as pretraining writes it: learning-curve stages, the curve a resumed run
carries on, the card of a new best, and the evaluations that did not beat the shipped weights (`not_kept`).

`scripts/write_model_card.py` turns the card into MODEL_CARD.md and explains each curve stage by these labels.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

from backend.atomic import atomic_write_json
from backend.models.embedded import card_path, embedded_metrics
from backend.training.pretrain.config import PretrainConfig
from backend.training.pretrain.evaluate import CAMERA_EVAL_SEED, CAMERA_WH, EVAL_SEED

__all__ = ["FOURIER_BUG_STAGE", "FIXED_FOURIER_STAGE", "MIXED_RENDER_STAGE_PREFIX", "INPUT_CHANGE_STAGE_PREFIX",
           "CARRIED_CARD_KEYS", "curve_stage", "merge_curves", "best_card", "record_not_kept"]

# learning-curve stage labels (scripts/write_model_card.py explains each stage by them)
FOURIER_BUG_STAGE = "std-64 Fourier matrix (bug)"  # the first stretch of the shipped curve (up to step 2500)
FIXED_FOURIER_STAGE = "fixed Fourier matrix"
MIXED_RENDER_STAGE_PREFIX = "renders "
INPUT_CHANGE_STAGE_PREFIX = "input "  # the evaluation recording a change of input size (scripts/resize_embedded.py)
# card fields a run keeps from the card it resumed from: `input_resized`, the changes of input size [{step, from_px, to_px}]
CARRIED_CARD_KEYS = ("input_resized",)


def curve_stage(cfg: PretrainConfig) -> str:
    """The learning-curve stage label of evaluations made under `cfg`."""
    size = cfg.input_size
    if max(cfg.render_sides) > size:
        return f"{MIXED_RENDER_STAGE_PREFIX}{min(cfg.render_sides)}-{max(cfg.render_sides)} px, resized"
    return FIXED_FOURIER_STAGE


def merge_curves(run: list[dict[str, Any]], shipped: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The learning curve of a resumed run: its checkpoint's evaluations, with the shipped card's fields winning
    where both hold the same step (the card is the published record and may have been corrected, e.g. a stage
    label), in step order. A step may hold several evaluations (e.g. before and after a change of input size);
    the k-th at a step in the run matches the k-th at that step in the card."""
    by_step: dict[tuple[int, int], dict[str, Any]] = {}
    seen: dict[int, int] = {}
    for c in shipped:
        if isinstance(c, dict) and "step" in c:
            k = seen[c["step"]] = seen.get(c["step"], -1) + 1
            by_step[(c["step"], k)] = c
    out, seen = [], {}
    for c in run:
        if isinstance(c, dict) and "step" in c:
            k = seen[c["step"]] = seen.get(c["step"], -1) + 1
            out.append(dict(c, **by_step.get((c["step"], k), {})))
    return out


def best_card(cfg: PretrainConfig, *, card: dict[str, Any], step: int, metrics: dict[str, float],
              curve: list[dict[str, Any]], lr_from: int, input_px: int) -> dict[str, Any]:
    """The card of weights that beat the shipped ones at `step`: recipe, metrics, curve, evaluation protocol, and the
    history of the previous `card` the run does not re-measure (CARRIED_CARD_KEYS)."""
    carried = {k: card[k] for k in CARRIED_CARD_KEYS if k in card}
    return carried | {"model": cfg.model, "step": step, "config": asdict(cfg), "metrics": metrics, "curve": curve,
                      "selected_on": cfg.select_on, "lr_cycle_from": lr_from,
                      "eval": {"seed": EVAL_SEED, "images": cfg.eval_images, "resolution": input_px,
                               "camera_seed": CAMERA_EVAL_SEED, "camera_wh": list(CAMERA_WH)}}


def record_not_kept(name: str, entry: dict[str, Any], *, root: Path | None = None) -> None:
    """Append a held-out evaluation that did not beat the shipped weights to their card's `not_kept` list.

    The card's `curve` holds the evaluations of the run up to the shipped step; without this, evaluations after
    it (a cycle that scored lower) would leave no trace in the repository. A later new best replaces the card
    (its curve then includes them). Written atomically; the weights are untouched.
    """
    card = embedded_metrics(name, root=root) or {}
    kept = [e for e in card.get("not_kept", []) if e.get("step") != entry.get("step")]
    atomic_write_json(card_path(name, root=root), card | {"not_kept": kept + [entry]})

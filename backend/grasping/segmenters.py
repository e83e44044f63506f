"""Segmentation as the evaluation sees it: a callable from (frame, prompt point) to a mask, and the prompt.

    Segmenter = Callable[[RGBDFrame, tuple[float, float]], bool[H, W]]

Built-ins: `oracle` (the ground-truth visible mask of the instance under the point: the planner's ceiling) and
`box-only` (the whole tight ground-truth box of that instance: what no segmentation gives). Any other name or
path is loaded with `backend.models.loading.load_model` and wrapped by `ModelSegmenter` (one positive click,
SAM's multimask output, the mask with the highest predicted IoU).

The prompt is one positive point at the target's visible interior point farthest from its boundary, from ground
truth, so prompting is identical for every model.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from backend.data.frame import RGBDFrame
from backend.errors import ConfigError, PromptError
from backend.grasping.config import REFERENCE_MODELS
from backend.models.prompt import Prompt, farthest_interior_point

__all__ = ["Segmenter", "interior_point", "oracle", "box_only", "ModelSegmenter", "make_segmenter", "mask_iou",
           "model_identity"]

Segmenter = Callable[[RGBDFrame, tuple[float, float]], np.ndarray]


def interior_point(mask: np.ndarray) -> tuple[float, float]:
    """The pixel (x, y) of `mask` (bool[H, W]) farthest from its boundary (ties: the first in row-major order).

    Raises:
        PromptError: the mask is empty.
    """
    m = np.asarray(mask, bool)
    if not m.any():
        raise PromptError("cannot place a prompt point on an empty mask: the target is not visible")
    x, y = farthest_interior_point(m)
    return float(x), float(y)


def _instance_at(frame: RGBDFrame, point: tuple[float, float]) -> int:
    x, y = int(round(point[0])), int(round(point[1]))
    if not (0 <= x < frame.width and 0 <= y < frame.height):
        raise PromptError(f"prompt point ({point[0]:g}, {point[1]:g}) is outside the {frame.width}x{frame.height} image")
    return int(frame.instances[y, x])


def oracle(frame: RGBDFrame, point: tuple[float, float]) -> np.ndarray:
    """Ground-truth visible mask bool[H, W] of the instance under `point` (empty on background)."""
    iid = _instance_at(frame, point)
    return (frame.instances == iid) if iid > 0 else np.zeros((frame.height, frame.width), bool)


def box_only(frame: RGBDFrame, point: tuple[float, float]) -> np.ndarray:
    """The whole tight ground-truth box bool[H, W] of the instance under `point` (empty on background)."""
    gt = oracle(frame, point)
    out = np.zeros_like(gt)
    if gt.any():
        ys, xs = np.nonzero(gt)
        out[ys.min():ys.max() + 1, xs.min():xs.max() + 1] = True
    return out


def mask_iou(pred: np.ndarray, gt: np.ndarray) -> float:
    """Intersection over union of two bool[H, W] masks (1.0 when both are empty)."""
    p, g = np.asarray(pred, bool), np.asarray(gt, bool)
    union = int(np.logical_or(p, g).sum())
    return 1.0 if union == 0 else float(np.logical_and(p, g).sum()) / union


class ModelSegmenter:
    """A loaded SAM model behind the `Segmenter` interface.

    Args:
        model: a `backend.models.handle.LoadedModel`.
        adapter: which adapter to use (None: zero-shot); default the model's active one.
        multimask: ask for SAM's 3 candidates and keep the best-scoring one (right for a single click).
    """

    def __init__(self, model: Any, *, multimask: bool = True, **predictor_kwargs: Any) -> None:
        from backend.models.predictor import SamPredictor  # torch: loaded by model rows only, never by the references

        self.model = model
        self.predictor = SamPredictor(model, **predictor_kwargs)
        self.multimask = multimask
        self.last_timings: dict[str, Any] = {}

    def __call__(self, frame: RGBDFrame, point: tuple[float, float]) -> np.ndarray:
        self.predictor.set_image(frame)
        pred = self.predictor.predict(Prompt.point(point[0], point[1]), multimask=self.multimask)
        self.last_timings = dict(pred.timings)
        return np.asarray(pred.best_mask, bool)


def make_segmenter(name: str, *, device: str = "cpu", weights_dir: str | Path | None = None) -> Segmenter:
    """The segmenter of a table row: `oracle`, `box-only`, or a model name / checkpoint / run directory.

    Raises:
        ModelError / CheckpointError: the model cannot be found or loaded (the message says what to do).
    """
    if name == "oracle":
        return oracle
    if name == "box-only":
        return box_only
    from backend.models.loading import load_model  # torch: model rows only, never the references

    # Names, checkpoint files and run directories are all resolved by the model layer.
    model = load_model(os.path.expanduser(name), device=device, weights_dir=weights_dir)
    return ModelSegmenter(model)


_WEIGHT_SUFFIXES = (".safetensors", ".pth", ".pt", ".bin")


def model_identity(name: str) -> str:
    """What a table row's weights are, so trials made with other weights under the same name are not reused.

    `oracle` / `box-only` are themselves. A registry name is `base_identity` of its shipped weights ("random:..."
    without them). A checkpoint file is its sha256; a run or adapter directory is the sha256 of its weight files
    (`*.safetensors`, `*.pth`, `*.pt`, `*.bin`, adapter_config.json) plus, for a run trained on the shipped
    weights ("weights": "embedded" in its config.json), the shipped base weights' identity: a re-pretrained
    sam-tiny makes old adapter trials stale too.

    Returns:
        A short string, e.g. "sam-tiny@sha256:0123456789abcdef" or "dir:sha256:...+sam-tiny@sha256:...".
    """
    if name in REFERENCE_MODELS:
        return name
    from backend.models.identity import base_identity, file_sha16  # torch: model rows only, never the references

    path = Path(os.path.expanduser(name))
    if path.is_file():
        return f"file:sha256:{file_sha16(path)}"
    if path.is_dir():
        h = hashlib.sha256()
        for f in sorted(path.rglob("*")):
            if f.is_file() and (f.suffix in _WEIGHT_SUFFIXES or f.name == "adapter_config.json"):
                h.update(str(f.relative_to(path)).encode())
                h.update(file_sha16(f).encode())
        ident = f"dir:sha256:{h.hexdigest()[:16]}"
        cfg = path / "config.json"
        if cfg.is_file():
            try:
                c = json.loads(cfg.read_text(encoding="utf-8"))
            except (OSError, json.JSONDecodeError):
                c = {}
            if c.get("weights") == "embedded" and isinstance(c.get("model"), str):
                try:
                    ident += "+" + base_identity(c["model"], "embedded")
                except ConfigError:  # no shipped weights for that model: the dir hash alone
                    pass
        return ident
    try:
        return base_identity(name, "embedded")
    except ConfigError:  # a registry model without shipped weights runs random-init
        return f"random:{name}"

"""Configs of fine-tuning: loss, prompt sampling and the run itself (the adaptation method and depth fusion are
configured by the model layer's `AdapterConfig` / `DepthConfig`, nested here).

Light module (no torch): the job queue imports it at submit time to validate a config. Every config is a
dataclass with defaults, validation in `__post_init__` (a `ConfigError`, which is a `ValueError`, naming the
field) and a JSON round-trip (`to_dict` / `from_dict`, `to_json` / `from_json`). Runtime-only settings (device,
threads, progress callback) are arguments of `finetune`, never fields here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from backend.config_json import JsonConfig, require, require_int
from backend.errors import ConfigError
from backend.models.adapter_config import METHODS, PEFT_METHODS, AdapterConfig
from backend.models.depth_config import DepthConfig

__all__ = ["METHODS", "PEFT_METHODS", "AdapterConfig", "DepthConfig", "LossConfig", "PromptConfig",
           "FinetuneConfig", "config_differences"]

# fields that name a file or folder: two spellings of one path (relative / absolute) are the same run
_PATH_FIELDS = ("workspace", "weights", "dataset", "depth.checkpoint")


@dataclass
class LossConfig(JsonConfig):
    """L = dice + BCE + edge_weight * L_edge (+ iou_weight * IoU-head MSE)."""

    edge_weight: float = field(default=0.5, metadata={
        "help": "lambda of the boundary-band BCE (paper: 0.5; 0 = \"w/o edge\")"})
    band_px: int = field(default=2, metadata={
        "help": "width of the ground-truth boundary band in pixels at the model input resolution"})
    iou_weight: float = field(default=1.0, metadata={
        "help": "weight of the IoU-prediction head's MSE (keeps the multimask choice meaningful)"})

    def __post_init__(self) -> None:
        require(self.edge_weight >= 0, "LossConfig", "edge_weight", f"must be >= 0, got {self.edge_weight}")
        require(isinstance(self.band_px, int) and self.band_px >= 1, "LossConfig", "band_px",
                 f"must be an integer >= 1, got {self.band_px!r}")
        require(self.iou_weight >= 0, "LossConfig", "iou_weight", f"must be >= 0, got {self.iou_weight}")


@dataclass
class PromptConfig(JsonConfig):
    """Training prompt sampling (evaluation prompts are deterministic and not configurable).

    Args:
        prompts_per_image: target objects decoded through one image embedding per step.
        box_fraction: share of those prompts that are (jittered) boxes; the rest are one random positive point.
        box_noise: box jitter std as a fraction of the box side.
        correction_prob: probability per step of one corrective-click round fed back with the previous mask.
        min_area_px: objects smaller than this at input resolution are not used as targets.
    """

    prompts_per_image: int = 8
    box_fraction: float = 0.5
    box_noise: float = 0.1
    correction_prob: float = 0.5
    min_area_px: int = 4

    def __post_init__(self) -> None:
        c = "PromptConfig"
        require(isinstance(self.prompts_per_image, int) and self.prompts_per_image >= 1, c, "prompts_per_image",
                 f"must be an integer >= 1, got {self.prompts_per_image!r}")
        for f in ("box_fraction", "correction_prob"):
            require(0 <= getattr(self, f) <= 1, c, f, f"must be in [0, 1], got {getattr(self, f)}")
        require(self.box_noise >= 0, c, "box_noise", f"must be >= 0, got {self.box_noise}")
        require(self.min_area_px >= 1, c, "min_area_px", f"must be >= 1, got {self.min_area_px}")


@dataclass
class FinetuneConfig(JsonConfig):
    """One fine-tuning run: base model, data, method, schedule. Saved as config.json in the run folder.

    Each field's help (`metadata["help"]`) is also its `python -m backend.training` flag's help. With
    `min_lr_ratio = 1` the LR is constant after warmup, so step k of an `eval_at` curve is what a k-step run would
    score. A smaller `image_size` trains several times faster (bench/bench_input_size.py: a sam-tiny LoRA step at
    256 px took 1/4.0 of the time at 384 px); the run, its evaluation and the studio all use the run's size. The
    study trains every row's decoder alike (`decoder_lr`: the lr the positive control chose), while each encoder
    method keeps its own (VeRA's higher range would otherwise also over-train the decoder).
    """

    _nested = {"adapter": AdapterConfig, "depth": DepthConfig, "loss": LossConfig, "prompts": PromptConfig}

    run_name: str = field(default="", metadata={"help": "folder name under <workspace>/runs/ ('' = "
                                                        "\"<method>-<dataset name>-s<seed>\")"})
    workspace: str = field(default="sessions", metadata={"help": "workspace folder holding runs/"})
    model: str = field(default="sam-tiny", metadata={"help": "registry name of the base architecture"})
    weights: str = field(default="embedded", metadata={
        "help": "base weights: 'embedded' (shipped with the repo), 'random' (seeded by --base-seed; tests and "
                "benchmarks only) or a safetensors path"})
    base_seed: int = field(default=0, metadata={"help": "torch seed of the random base (only with weights=random)"})
    image_size: int | None = field(default=None, metadata={
        "help": "model input side in px (default: the model's own, 384 for sam-tiny; 256 trains about 3.5x faster); "
                "the base runs at this size with its position embeddings interpolated"})
    dataset: str = field(default="toy", metadata={
        "help": "dataset root (any registered layout) or 'toy' (a tiny procedural RGB-D domain for demos)"})
    fmt: str | None = field(default=None, metadata={"help": "dataset format (default: detect from the layout)"})
    train_split: str | None = field(default="train", metadata={"help": "split trained on"})
    val_split: str | None = field(default="val", metadata={"help": "split of the final evaluation"})
    max_train_frames: int | None = field(default=None, metadata={"help": "cap on training frames read (default: all)"})
    max_val_frames: int | None = field(default=None, metadata={"help": "cap on validation frames read (default: all)"})
    steps: int = field(default=200, metadata={"help": "optimisation steps (ignored when epochs is set)"})
    epochs: int | None = field(default=None, metadata={
        "help": "passes over the training frames (steps = epochs * ceil(frames / batch_images))"})
    batch_images: int = field(default=2, metadata={
        "help": "images per micro-batch (each image decodes prompts.prompts_per_image prompts)"})
    grad_accum: int = field(default=1, metadata={"help": "micro-batches accumulated per optimisation step"})
    lr: float = field(default=1e-4, metadata={"help": "AdamW learning rate (paper: 1e-4)"})
    decoder_lr: float | None = field(default=None, metadata={
        "help": "the mask decoder's learning rate when it differs from the adapter's (default: lr for every "
                "trainable weight)"})
    weight_decay: float = field(default=0.01, metadata={"help": "AdamW weight decay (paper: 0.01)"})
    warmup: int = field(default=20, metadata={"help": "linear warmup steps"})
    min_lr_ratio: float = field(default=0.01, metadata={"help": "cosine floor as a fraction of lr"})
    grad_clip: float = field(default=1.0, metadata={"help": "max gradient norm (0 = no clipping)"})
    seed: int = field(default=42, metadata={"help": "seed of prompt sampling, batch order and adapter initialisation"})
    ckpt_every: int = field(default=50, metadata={
        "help": "steps between checkpoints (the last step always writes one)"})
    log_every: int = field(default=1, metadata={"help": "steps between lines of train_log.jsonl"})
    eval_at: tuple[int, ...] = field(default=(), metadata={  # no learning curve unless asked: each point costs one
        "help": "steps at which the run also evaluates on val_split, one line each in curve.jsonl (a learning curve; "
                "a resumed run never evaluates a step twice)"})
    bf16: bool = field(default=True, metadata={"help": "bf16 autocast when running on CUDA (ignored on CPU)"})
    adapter: AdapterConfig = field(default_factory=AdapterConfig, metadata={"help": "how the image encoder adapts"})
    depth: DepthConfig = field(default_factory=DepthConfig, metadata={"help": "gated depth fusion"})
    loss: LossConfig = field(default_factory=LossConfig, metadata={"help": "the loss terms"})
    prompts: PromptConfig = field(default_factory=PromptConfig, metadata={"help": "training prompt sampling"})

    def __post_init__(self) -> None:
        c = "FinetuneConfig"
        for k, sub in self._nested.items():
            v = getattr(self, k)
            if isinstance(v, dict):
                setattr(self, k, sub.from_dict(v))
            elif not isinstance(v, sub):
                raise ConfigError(f"{c}.{k} must be a {sub.__name__} or a dict, got {type(v).__name__}")
        require(isinstance(self.model, str) and bool(self.model), c, "model", "must be a registry name")
        require(bool(self.weights), c, "weights", "must be 'embedded', 'random' or a safetensors path")
        require(bool(self.dataset), c, "dataset", "must be a dataset root or 'toy'")
        require("/" not in self.run_name and "\\" not in self.run_name and self.run_name not in (".", ".."),
                 c, "run_name", f"must be a plain folder name, got {self.run_name!r}")
        for f, hi in (("steps", 10**8), ("batch_images", 1024), ("grad_accum", 1024), ("ckpt_every", 10**8),
                      ("log_every", 10**8)):
            require_int(getattr(self, f), c, f, lo=1, hi=hi)
        require(self.image_size is None or (isinstance(self.image_size, int) and not isinstance(self.image_size, bool)
                                            and 32 <= self.image_size <= 4096 and self.image_size % 8 == 0),
                c, "image_size", f"must be None or a multiple of 8 px in [32, 4096], got {self.image_size!r}")
        for f in ("epochs", "max_train_frames", "max_val_frames"):
            require_int(getattr(self, f), c, f, lo=1, hi=10**6, none_ok=True)
        require(0 < self.lr < 1, c, "lr", f"must be in (0, 1), got {self.lr}")
        require(self.decoder_lr is None or 0 < self.decoder_lr < 1, c, "decoder_lr",
                f"must be None or in (0, 1), got {self.decoder_lr}")
        require(self.weight_decay >= 0, c, "weight_decay", f"must be >= 0, got {self.weight_decay}")
        require(isinstance(self.warmup, int) and self.warmup >= 0, c, "warmup", f"must be an integer >= 0, got {self.warmup!r}")
        require(0 <= self.min_lr_ratio <= 1, c, "min_lr_ratio", f"must be in [0, 1], got {self.min_lr_ratio}")
        require(self.grad_clip >= 0, c, "grad_clip", f"must be >= 0, got {self.grad_clip}")
        self.eval_at = tuple(self.eval_at)
        require(all(isinstance(v, int) and v >= 1 for v in self.eval_at) and list(self.eval_at) ==
                sorted(set(self.eval_at)), c, "eval_at", f"must be increasing integers >= 1, got {self.eval_at!r}")

    @property
    def resolved_run_name(self) -> str:
        """`run_name`, or "<method>[-depth]-<dataset name>-s<seed>" when it is empty."""
        if self.run_name:
            return self.run_name
        ds = self.dataset.rstrip("/").replace("\\", "/").split("/")[-1] or "data"
        depth = "-depth" if self.depth.enabled else ""
        return f"{self.adapter.method}{depth}-{ds}-s{self.seed}"


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _same_path(a: Any, b: Any) -> bool:
    return (isinstance(a, str) and isinstance(b, str)
            and Path(a).expanduser().resolve() == Path(b).expanduser().resolve())


def config_differences(old: FinetuneConfig, new: FinetuneConfig) -> list[str]:
    """The dotted fields whose values differ between two configs, as "field: old -> new" (empty: the same run).

    A path field (workspace, weights, dataset, depth.checkpoint) spelled differently but naming the same file or
    folder (relative against the current directory) is no difference: a run started with `datasets/x` resumes when
    given `/abs/datasets/x`.
    """
    a, b = _flat(old.to_dict()), _flat(new.to_dict())
    diffs = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        if va != vb and not (k in _PATH_FIELDS and _same_path(va, vb)):
            diffs.append(f"{k}: {va!r} -> {vb!r}")
    return diffs

"""The pretraining recipe of the embedded `sam-tiny`: `PretrainConfig`, saved in every checkpoint and card."""

from __future__ import annotations

from dataclasses import dataclass

from backend.config_json import JsonConfig, require
from backend.models.registry import model_spec

__all__ = ["PretrainConfig", "SELECT_KEYS", "DEFAULT_RENDER_SIDES", "default_render_sides"]

SELECT_KEYS = ("camera_point_miou", "point_miou")
DEFAULT_RENDER_SIDES = (384, 512, 640)  # with the input side, see default_render_sides


def default_render_sides(image_size: int) -> tuple[int, ...]:
    """Render sides (pixels, ascending) for a model input of `image_size` px: the input and the DEFAULT_RENDER_SIDES
    above it."""
    return (image_size, *(s for s in DEFAULT_RENDER_SIDES if s > image_size))


@dataclass
class PretrainConfig(JsonConfig):
    """Pretraining recipe of `sam-tiny`.

    Args:
        model: registry name to pretrain.
        steps: total optimisation steps of the schedule (a run may stop earlier and resume).
        batch_images: images per step (each encoder pass is amortised over `prompts_per_image` prompts).
        prompts_per_image: prompts per image, half points and half boxes.
        lr: peak AdamW learning rate; weight_decay: AdamW weight decay.
        warmup: linear warmup steps; min_lr_ratio: cosine floor as a fraction of lr.
        iou_loss_weight: weight of the IoU-head MSE (1 left the head picking poor masks; 10 fixed it).
        iou_trunk_grad: factor on the IoU loss's gradient where it leaves the IoU head for the shared decoder and
            encoder. At 1, the weighted IoU term's gradient is ~10x the mask loss's and, after clipping, starves
            the masks; 0.1 gives the trunk SAM's weight-1 IoU loss while the head still learns at weight 10.
        correction_prob: probability per step of one corrective-click round with mask feedback.
        curriculum_steps: steps over which scene complexity ramps from 0 (1-4 objects) to 1 (up to 12).
        seed: seed of the training image stream and of model init.
        eval_every, ckpt_every: steps between held-out evaluations / local checkpoints.
        eval_images: held-out natural images (seed EVAL_SEED) evaluated each time.
        render_sides: longest sides (pixels) the training images are rendered at, drawn uniformly per image, then
            resized to the model's input as any frame is (SAM's resize-longest-side, anti-aliased). Rendering only
            at the input size (128) left the model unprepared for camera frames: at 640x480 the same scene
            statistics give finer textures and smaller fragments after the resize (held-out point mIoU 0.49 at
            128x96 vs 0.43 at 640x480 on the same seeds, step 7500). Empty (the default): the model's input side
            and each of DEFAULT_RENDER_SIDES above it, so the sides follow the registry's `image_size`.
        select_on: held-out metric whose improvement replaces the shipped weights (`camera_point_miou`: rendered
            at 640x480 and resized, as bench_sam_tiny.py measures; `point_miou`: rendered at the input size).
        image_size: the input side (px) the model trains and is evaluated at; None (the default): the registry's.
            Another side runs the same weights with their position embeddings interpolated (as fine-tuning's
            `--image-size` does); the shipped weights are always written back at the registry's side, and the
            card's curve records the side each evaluation ran at (`input_px`).
    """

    _tuples = ("render_sides",)

    model: str = "sam-tiny"
    steps: int = 12000
    batch_images: int = 8
    prompts_per_image: int = 8
    lr: float = 4e-4
    weight_decay: float = 0.01
    warmup: int = 300
    min_lr_ratio: float = 0.05
    iou_loss_weight: float = 10.0
    iou_trunk_grad: float = 0.1
    correction_prob: float = 0.5
    curriculum_steps: int = 2000
    seed: int = 0
    eval_every: int = 500
    ckpt_every: int = 100
    eval_images: int = 48
    render_sides: tuple[int, ...] = ()
    select_on: str = "camera_point_miou"
    image_size: int | None = None

    @property
    def input_size(self) -> int:
        """The input side (px) this recipe trains at: `image_size`, or the registry's."""
        return self.image_size or model_spec(self.model).image_size

    def __post_init__(self) -> None:
        c = "PretrainConfig"
        patch = model_spec(self.model).patch
        require(self.image_size is None or (isinstance(self.image_size, int) and not isinstance(self.image_size, bool)
                                            and self.image_size >= 4 * patch and self.image_size % patch == 0),
                c, "image_size", f"must be None or a multiple of the patch size ({patch} px) of at least "
                                 f"{4 * patch} px, got {self.image_size!r}")
        size = self.input_size
        for f in ("steps", "batch_images", "eval_every", "ckpt_every", "eval_images"):
            require(getattr(self, f) >= 1, c, f, f"must be >= 1, got {getattr(self, f)}")
        require(self.prompts_per_image >= 2 and self.prompts_per_image % 2 == 0, c, "prompts_per_image",
                f"must be an even number >= 2, got {self.prompts_per_image}")
        require(0 < self.lr < 1, c, "lr", f"must be in (0, 1), got {self.lr}")
        require(self.warmup >= 0, c, "warmup", f"must be >= 0, got {self.warmup}")
        require(0 <= self.correction_prob <= 1, c, "correction_prob", f"must be in [0, 1], got {self.correction_prob}")
        self.render_sides = tuple(int(v) for v in self.render_sides) or default_render_sides(size)
        require(min(self.render_sides) >= size, c, "render_sides",
                f"must each be >= the model's input size ({size}), got {self.render_sides} (leave it empty for the "
                f"input side and {' / '.join(map(str, DEFAULT_RENDER_SIDES))} above it)")
        require(self.select_on in SELECT_KEYS, c, "select_on", f"must be one of {SELECT_KEYS}, got {self.select_on!r}")

"""Config of the `cka` job kind (light: no torch at import, so submitting a job stays fast)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from backend.config_json import JsonConfig, require, require_int, require_str
from backend.errors import ConfigError
from backend.paths import check_name

__all__ = ["CkaJobConfig", "MAX_IMAGES", "MAX_TOKENS"]

MAX_IMAGES = 5000  # images per subset and domain (the studio form's limit): their activations are held at once
MAX_TOKENS = 4096  # tokens kept per image and block (sam-vit-h has 4096 per image)


@dataclass
class CkaJobConfig(JsonConfig):
    """A layer-wise similarity analysis run as a job.

    Args:
        model: registry name (`sam-tiny`), `random:<name>`, or a checkpoint path.
        source: dataset path of the source (natural) domain, inside the data root.
        target: dataset path of the target (robotic) domain.
        measure: "domain" (the default of docs/design.md) or "paired" (`model` vs `other` on the `source` images: which
            blocks a fine-tune moved; `target` is then unused).
        n_images: images per seed subset and domain.
        seeds: number of image subsets (mean ± std over them).
        tokens_per_image: tokens kept per image and block (None = all).
        name: file name of the report under <workspace>/analysis/ (a plain name; derived from model/source/target
            if empty).
        other: paired only: the second model, a fine-tune run folder inside the workspace (or a checkpoint path).
        tokens: "valid" drops tokens wholly in the resize padding; "all" keeps them.
        floor: domain only: also measure the same-domain floor and which blocks are shifted beyond it.
    """

    model: str = "sam-tiny"
    source: str = "demo/natural"
    target: str = "demo/transparent"
    measure: str = "domain"
    n_images: int = 40
    seeds: int = 5
    tokens_per_image: int | None = 64
    name: str = ""
    extra: dict[str, Any] = field(default_factory=dict)
    other: str = ""  # the paired measure's second model
    tokens: str = "valid"  # padding tokens pull every similarity towards 1
    floor: bool = True  # without it nobody can tell noise from shift

    def __post_init__(self) -> None:
        c = "CkaJobConfig"
        for f in ("model", "source", "target", "other"):
            require_str(getattr(self, f), c, f)
        require(self.model != "", c, "model", "must name a model")
        require_int(self.n_images, c, "n_images", lo=2, hi=MAX_IMAGES)
        require_int(self.seeds, c, "seeds", lo=1, hi=20)
        require_int(self.tokens_per_image, c, "tokens_per_image", lo=1, hi=MAX_TOKENS, none_ok=True)
        require(isinstance(self.floor, bool), c, "floor", f"must be true or false, got {self.floor!r}")
        require(isinstance(self.extra, dict) and len(str(self.extra)) <= 4096, c, "extra",
                f"must be a small JSON object, got {type(self.extra).__name__}")
        check_name(self.name, field="CkaJobConfig.name")
        if self.measure not in ("domain", "paired"):
            raise ConfigError(f"CkaJobConfig.measure must be 'domain' or 'paired', got {self.measure!r}")
        if self.measure == "domain" and (not self.source or not self.target):
            raise ConfigError("CkaJobConfig.source and .target must name datasets")
        if self.measure == "paired" and (not self.source or not self.other):
            raise ConfigError("a paired CkaJobConfig needs .other (the fine-tune run to compare with .model) and "
                              ".source (the images)")
        if self.tokens not in ("valid", "all"):
            raise ConfigError(f"CkaJobConfig.tokens must be 'valid' or 'all', got {self.tokens!r}")
        if self.n_images < 2:
            raise ConfigError(f"CkaJobConfig.n_images must be >= 2, got {self.n_images}")
        if not 1 <= self.seeds <= 20:
            raise ConfigError(f"CkaJobConfig.seeds must be in 1..20, got {self.seeds}")
        if self.tokens_per_image is not None and self.tokens_per_image < 1:
            raise ConfigError("CkaJobConfig.tokens_per_image must be >= 1 or null")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "CkaJobConfig":
        if not isinstance(d, dict):
            raise ConfigError(f"a CkaJobConfig must be a JSON object, got {type(d).__name__}")
        if "data_root" in d:
            raise ConfigError("CkaJobConfig has no data_root: the data root is the worker's setting (--data-root), "
                              "never a job's; give the datasets relative to it")
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ConfigError(f"unknown CkaJobConfig fields {sorted(unknown)}; known: {sorted(cls.__dataclass_fields__)}")
        return cls(**d)

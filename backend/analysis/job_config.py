"""Config of the `cka` job kind (light: no torch at import, so submitting a job stays fast)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from backend.errors import ConfigError

__all__ = ["CkaJobConfig"]


@dataclass
class CkaJobConfig:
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
        name: file name of the report under <workspace>/analysis/ (derived from model/source/target if empty).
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
    data_root: str = "datasets"  # resolved by the submitter; paths are confined to it
    extra: dict[str, Any] = field(default_factory=dict)
    other: str = ""  # the paired measure's second model
    tokens: str = "valid"  # padding tokens pull every similarity towards 1
    floor: bool = True  # without it nobody can tell noise from shift

    def __post_init__(self) -> None:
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

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "CkaJobConfig":
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ConfigError(f"unknown CkaJobConfig fields {sorted(unknown)}; known: {sorted(cls.__dataclass_fields__)}")
        return cls(**d)

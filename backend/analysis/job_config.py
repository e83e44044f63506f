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
        measure: "domain" (the default of DESIGN.md) — "paired" needs two models and is CLI-only for now.
        n_images: images per seed subset and domain.
        seeds: number of image subsets (mean ± std over them).
        tokens_per_image: tokens kept per image and block (None = all).
        name: file name of the report under <workspace>/analysis/ (derived from model/source/target if empty).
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

    def __post_init__(self) -> None:
        if self.measure != "domain":
            raise ConfigError(f"CkaJobConfig.measure must be 'domain' for a job, got {self.measure!r}")
        if not self.source or not self.target:
            raise ConfigError("CkaJobConfig.source and .target must name datasets")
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

"""Result types of the layer-wise analysis: `LayerSimilarity` per block and `LayerSimilarityReport`, with JSON IO.

Every report names its measure ("domain" or "paired") and carries the exact definition string of what its
numbers are, so no plot or table can show one measure labelled as another.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from backend.atomic import atomic_write_json
from backend.errors import ConfigError, RepSAMError

__all__ = ["MEASURES", "DEFINITIONS", "MEAN_SHIFT_DEFINITION", "definition", "LayerSimilarity",
           "LayerSimilarityReport", "ReportFileError"]

MEASURES = ("domain", "paired")

DEFINITIONS: dict[str, str] = {
    "domain": "domain CKA: rho_l = <S_s, S_t>_F / (||S_s||_F ||S_t||_F), S_s and S_t the centred (1/n) "
    "covariances of block l's output tokens over the source and the target image set (unpaired, streamed "
    "float64 moments)",
    "paired": "paired linear CKA (Kornblith et al. 2019, biased HSIC): ||X~^T Y~||_F^2 / (||X~^T X~||_F "
    "||Y~^T Y~||_F) between block l's output tokens of model A (X) and model B (Y) on the same images",
    "paired-debiased": "paired linear CKA (Kornblith et al. 2019) with the debiased U-statistic HSIC (Song et "
    "al. 2012) between block l's output tokens of model A and model B on the same images",
}
MEAN_SHIFT_DEFINITION = "mean shift: ||mu_s - mu_t||^2 / (tr S_s + tr S_t) of block l's output tokens"

_VERSION = 1


class ReportFileError(RepSAMError):
    """A saved analysis report is missing or not a report this version can read."""


def definition(measure: str, *, debiased: bool = False) -> str:
    """The exact definition string of a measure (`ConfigError` for an unknown one)."""
    if measure not in MEASURES:
        raise ConfigError(f"measure must be one of {MEASURES}, got {measure!r}")
    return DEFINITIONS["paired-debiased" if measure == "paired" and debiased else measure]


def _num(v: float | None) -> float | None:
    """JSON-safe float (nan/inf -> None)."""
    return None if v is None or not math.isfinite(v) else float(v)


@dataclass(frozen=True)
class LayerSimilarity:
    """The similarity of one encoder block, mean ± std over seeds (image subsets).

    Args:
        layer: block index, 0-based as in `vision_encoder.layers.N`.
        value: mean over seeds of the measure named by `definition`; std: standard deviation over seeds (ddof=1,
            0 for one seed).
        n_images: images per seed subset (per domain); n_tokens: tokens accumulated per seed and domain.
        definition: what `value` is (one of `DEFINITIONS`).
        per_seed: the value of each seed, in `seeds` order.
        mean_shift / mean_shift_std: the mean-shift term over seeds (domain measure only, else None).
    """

    layer: int
    value: float
    std: float
    n_images: int
    n_tokens: int
    definition: str
    per_seed: tuple[float, ...] = ()
    mean_shift: float | None = None
    mean_shift_std: float | None = None

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.update(value=_num(self.value), std=_num(self.std), per_seed=[_num(v) for v in self.per_seed],
                 mean_shift=_num(self.mean_shift), mean_shift_std=_num(self.mean_shift_std))
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "LayerSimilarity":
        nan = float("nan")
        return cls(layer=int(d["layer"]), value=nan if d["value"] is None else float(d["value"]),
                   std=nan if d["std"] is None else float(d["std"]), n_images=int(d["n_images"]),
                   n_tokens=int(d["n_tokens"]), definition=str(d["definition"]),
                   per_seed=tuple(nan if v is None else float(v) for v in d.get("per_seed", ())),
                   mean_shift=d.get("mean_shift"), mean_shift_std=d.get("mean_shift_std"))


@dataclass(frozen=True)
class LayerSimilarityReport:
    """One layer-wise analysis run.

    Args:
        model: registry name as analysed, `random:<name>` for a random-init model.
        source, target: dataset labels (paths or names); for the paired measure `target` names model B.
        measure: "domain" | "paired"; definition: the exact definition of every layer's value.
        layers: one `LayerSimilarity` per encoder block, in block order.
        n_images: images per seed subset (per domain); tokens_per_image: tokens kept per image (None = all).
        seeds: the seeds that drew the image subsets; seconds: wall time of the analysis.
        notes: anything a reader must know (e.g. every seed saw the whole dataset).
        config: the resolved options of the run.
    """

    model: str
    source: str
    target: str
    measure: str
    definition: str
    layers: tuple[LayerSimilarity, ...]
    n_images: int
    tokens_per_image: int | None
    seeds: tuple[int, ...]
    seconds: float
    mean_shift_definition: str | None = None
    notes: tuple[str, ...] = ()
    config: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.measure not in MEASURES:
            raise ConfigError(f"LayerSimilarityReport.measure must be one of {MEASURES}, got {self.measure!r}")
        if [ls.layer for ls in self.layers] != list(range(len(self.layers))):
            raise ConfigError("LayerSimilarityReport.layers must list blocks 0..L-1 in order")

    @property
    def values(self) -> np.ndarray:
        """float64 [L] per-layer means."""
        return np.array([ls.value for ls in self.layers], dtype=np.float64)

    @property
    def stds(self) -> np.ndarray:
        """float64 [L] per-layer standard deviations over seeds."""
        return np.array([ls.std for ls in self.layers], dtype=np.float64)

    @property
    def is_random(self) -> bool:
        """True when the analysed model was a random-init builder, not pretrained weights."""
        return self.model.startswith("random:")

    def similarity(self) -> dict[int, float]:
        """layer -> mean value."""
        return {ls.layer: ls.value for ls in self.layers}

    def to_dict(self) -> dict[str, Any]:
        return {"version": _VERSION, "model": self.model, "source": self.source, "target": self.target,
                "measure": self.measure, "definition": self.definition,
                "mean_shift_definition": self.mean_shift_definition,
                "layers": [ls.to_dict() for ls in self.layers], "n_images": self.n_images,
                "tokens_per_image": self.tokens_per_image, "seeds": list(self.seeds), "seconds": self.seconds,
                "notes": list(self.notes), "config": self.config}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "LayerSimilarityReport":
        if d.get("version") != _VERSION:
            raise ReportFileError(f"report version {d.get('version')!r} is not {_VERSION}: re-run the analysis")
        return cls(model=d["model"], source=d["source"], target=d["target"], measure=d["measure"],
                   definition=d["definition"], layers=tuple(LayerSimilarity.from_dict(x) for x in d["layers"]),
                   n_images=int(d["n_images"]), tokens_per_image=d.get("tokens_per_image"),
                   seeds=tuple(int(s) for s in d["seeds"]), seconds=float(d["seconds"]),
                   mean_shift_definition=d.get("mean_shift_definition"), notes=tuple(d.get("notes", ())),
                   config=dict(d.get("config", {})))

    def save(self, path: str | Path) -> Path:
        """Write the report as JSON atomically (temp file + rename); returns the path."""
        path = Path(path)
        atomic_write_json(path, self.to_dict(), allow_nan=False)
        return path

    @classmethod
    def load(cls, path: str | Path) -> "LayerSimilarityReport":
        """Read a report written by `save` (`ReportFileError` if missing or unreadable)."""
        path = Path(path)
        if not path.is_file():
            raise ReportFileError(f"analysis report {path} does not exist: run `python -m backend.analysis` first")
        try:
            return cls.from_dict(json.loads(path.read_text()))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:  # ConfigError is a ValueError
            raise ReportFileError(f"{path} is not a valid analysis report ({e}); re-run the analysis") from e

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

__all__ = ["MEASURES", "TOKEN_MODES", "DEFINITIONS", "MEAN_SHIFT_DEFINITION", "definition", "LayerSimilarity",
           "LayerSimilarityReport", "ReportFileError"]

MEASURES = ("domain", "paired")
TOKEN_MODES = ("valid", "all")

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

_VERSION = 2  # 2: the same-domain floor, valid-token selection and size warnings
_OPTIONAL_FLOATS = ("mean_shift", "mean_shift_std", "floor", "floor_std", "shift", "shift_std", "shift_p",
                    "shift_p_holm")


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
        floor / floor_std / floor_per_seed: the same-domain floor (source vs a disjoint part of the source, same
            sizes and seeds; domain measure only, else None / ()).
        shift / shift_std: mean and std over seeds of (1 - value) - (1 - floor) = floor - value.
        shift_p / shift_p_holm: one-sided p of "shift > 0" over seeds, raw and Holm-adjusted across the blocks.
        shifted: True when the shift is distinguishable from zero (`shift_p_holm` < the report's alpha), None
            when it could not be tested (one seed, no floor).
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
    floor: float | None = None
    floor_std: float | None = None
    floor_per_seed: tuple[float, ...] = ()
    shift: float | None = None
    shift_std: float | None = None
    shift_p: float | None = None
    shift_p_holm: float | None = None
    shifted: bool | None = None

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.update({k: _num(getattr(self, k)) for k in _OPTIONAL_FLOATS})
        d.update(value=_num(self.value), std=_num(self.std), per_seed=[_num(v) for v in self.per_seed],
                 floor_per_seed=[_num(v) for v in self.floor_per_seed])
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "LayerSimilarity":
        nan = float("nan")
        fl = lambda v: nan if v is None else float(v)  # noqa: E731
        return cls(layer=int(d["layer"]), value=fl(d["value"]), std=fl(d["std"]), n_images=int(d["n_images"]),
                   n_tokens=int(d["n_tokens"]), definition=str(d["definition"]),
                   per_seed=tuple(fl(v) for v in d.get("per_seed", ())),
                   floor_per_seed=tuple(fl(v) for v in d.get("floor_per_seed", ())),
                   shifted=None if d.get("shifted") is None else bool(d["shifted"]),
                   **{k: None if d.get(k) is None else float(d[k]) for k in _OPTIONAL_FLOATS})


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
        tokens: "valid" (tokens whose patch lies wholly in the resize padding were dropped) or "all".
        floor_test: how `LayerSimilarity.shifted` was decided (None: the report has no floor).
        warnings: what makes the numbers hard to read (e.g. source and target of different sizes).
        image_sizes: "source" / "target" -> the distinct (height, width) of the images that entered.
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
    tokens: str = "valid"
    floor_test: str | None = None
    warnings: tuple[str, ...] = ()
    image_sizes: dict[str, list[list[int]]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.measure not in MEASURES:
            raise ConfigError(f"LayerSimilarityReport.measure must be one of {MEASURES}, got {self.measure!r}")
        if [ls.layer for ls in self.layers] != list(range(len(self.layers))):
            raise ConfigError("LayerSimilarityReport.layers must list blocks 0..L-1 in order")
        if self.tokens not in TOKEN_MODES:
            raise ConfigError(f"LayerSimilarityReport.tokens must be one of {TOKEN_MODES}, got {self.tokens!r}")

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

    @property
    def has_floor(self) -> bool:
        """True when every block carries the same-domain floor and its shift test."""
        return self.floor_test is not None and all(ls.floor is not None for ls in self.layers)

    def shifted_layers(self) -> list[int]:
        """Blocks whose shift beyond the floor is real (empty without a floor)."""
        return [ls.layer for ls in self.layers if ls.shifted]

    @property
    def target_name(self) -> str:
        """A short name of the target: the dataset folder's name (or model B's name for the paired measure)."""
        return Path(self.target).name or self.target

    def to_dict(self) -> dict[str, Any]:
        return {"version": _VERSION, "model": self.model, "source": self.source, "target": self.target,
                "measure": self.measure, "definition": self.definition,
                "mean_shift_definition": self.mean_shift_definition,
                "layers": [ls.to_dict() for ls in self.layers], "n_images": self.n_images,
                "tokens_per_image": self.tokens_per_image, "seeds": list(self.seeds), "seconds": self.seconds,
                "notes": list(self.notes), "config": self.config, "tokens": self.tokens,
                "floor_test": self.floor_test, "warnings": list(self.warnings), "image_sizes": self.image_sizes}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "LayerSimilarityReport":
        if d.get("version") != _VERSION:
            raise ReportFileError(f"report version {d.get('version')!r} is not {_VERSION}: re-run the analysis")
        return cls(model=d["model"], source=d["source"], target=d["target"], measure=d["measure"],
                   definition=d["definition"], layers=tuple(LayerSimilarity.from_dict(x) for x in d["layers"]),
                   n_images=int(d["n_images"]), tokens_per_image=d.get("tokens_per_image"),
                   seeds=tuple(int(s) for s in d["seeds"]), seconds=float(d["seconds"]),
                   mean_shift_definition=d.get("mean_shift_definition"), notes=tuple(d.get("notes", ())),
                   config=dict(d.get("config", {})), tokens=d.get("tokens", "valid"),
                   floor_test=d.get("floor_test"), warnings=tuple(d.get("warnings", ())),
                   image_sizes=dict(d.get("image_sizes", {})))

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

"""`AnalysisConfig`, the options of one layer-wise analysis (torch-free: the CLI builds its flags from it before
loading a model; `backend.analysis.layer_shift` runs it)."""

from __future__ import annotations

from dataclasses import dataclass, field

from backend.analysis.report import TOKEN_MODES
from backend.config_json import JsonConfig, require, require_int

__all__ = ["PROJECT_SEEDS", "AnalysisConfig"]

PROJECT_SEEDS = (42, 123, 456, 789, 1024)  # docs/design.md's five seeds


@dataclass(frozen=True)
class AnalysisConfig(JsonConfig):
    """Options of one layer-wise analysis (runtime settings such as the device are kept apart). Each field's help is
    also its `python -m backend.analysis` flag's, where it has one."""

    _tuples = ("seeds",)

    measure: str = field(default="domain", metadata={  # which of docs/design.md's two measures
        "help": "domain: source vs target through one model; paired: --model vs --other on the --source images",
        "choices": ("domain", "paired")})
    n_images: int = field(default=40, metadata={  # the paper's Table 1 used 500; 40 keeps a CPU run in minutes
        "help": "images per seed subset and dataset (capped at the dataset's size)"})
    seeds: tuple[int, ...] = field(default=PROJECT_SEEDS, metadata={  # mean ± std over image subsets, as in Table 1
        "help": "seeds of the image subsets; the std over them is the reported std"})
    tokens_per_image: int | None = field(default=None, metadata={  # bounds the accumulate cost on large grids
        "help": "tokens kept per image and block, drawn at random once per image (default: all)"})
    batch_size: int = field(default=8, metadata={"help": "images per forward pass"})  # a batch that fits a laptop
    debiased: bool = field(default=False, metadata={  # biased CKA is the standard; debiased removes the finite-n bias
        "help": "paired measure only: the U-statistic (debiased) HSIC instead of the biased one"})
    token_seed: int = field(default=0, metadata={"help": "seed of the token subsampling"})
    tokens: str = field(default="valid", metadata={  # padding tokens pull every similarity towards 1
        "help": "valid: drop tokens whose patch lies wholly in the resize padding; all: keep them",
        "choices": TOKEN_MODES})
    floor: bool = field(default=True, metadata={  # without a floor nobody can tell sampling noise from a domain shift
        "help": "domain measure: also measure the same-domain floor (source vs a disjoint part of the source)"})
    alpha: float = field(default=0.05, metadata={  # the usual 5 % family-wise error over the blocks
        "help": "family-wise error rate (Holm over the blocks) of the 'shifted beyond the floor' test"})

    def __post_init__(self) -> None:
        c = "AnalysisConfig"
        require(self.measure in ("domain", "paired"), c, "measure",
                f"must be 'domain' or 'paired', got {self.measure!r}")
        require_int(self.n_images, c, "n_images", lo=2, hi=10**6)
        require(isinstance(self.seeds, (list, tuple)) and len(self.seeds) > 0 and all(
            isinstance(s, int) and not isinstance(s, bool) for s in self.seeds) and len(set(self.seeds)) == len(
            self.seeds), c, "seeds", f"must be a non-empty list of distinct integers, got {self.seeds!r}")
        object.__setattr__(self, "seeds", tuple(self.seeds))
        require_int(self.tokens_per_image, c, "tokens_per_image", lo=1, hi=10**6, none_ok=True)
        require_int(self.batch_size, c, "batch_size", lo=1, hi=4096)
        require(isinstance(self.debiased, bool) and (not self.debiased or self.measure == "paired"), c, "debiased",
                f"must be true or false, and true applies to the paired measure only, got {self.debiased!r}")
        require_int(self.token_seed, c, "token_seed", lo=0, hi=2**63 - 1)
        require(self.tokens in TOKEN_MODES, c, "tokens", f"must be one of {TOKEN_MODES}, got {self.tokens!r}")
        require(isinstance(self.floor, bool), c, "floor", f"must be true or false, got {self.floor!r}")
        require(isinstance(self.alpha, (int, float)) and 0 < self.alpha < 1, c, "alpha",
                f"must be in (0, 1), got {self.alpha!r}")
        if self.measure == "paired":
            object.__setattr__(self, "floor", False)  # the floor is a property of two image sets

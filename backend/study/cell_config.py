"""Config of the `experiment_cell` job kind: one (variant, domain, seed) cell of an experiment suite.

Light module (no torch at import): the job queue imports it at submit time to validate a cell. The suite travels
as its JSON (`dataclasses.asdict(SuiteConfig)`), so a worker rebuilds exactly the suite the driver ran, and the
cell is checked against it (the variant is one of the suite's rows, the domain one of its domains, the seed one of
its seeds) before anything is stored.
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from backend.config_json import JsonConfig, require
from backend.errors import ConfigError

__all__ = ["ExperimentCellConfig", "ExperimentPlansConfig", "ExperimentLrConfig", "suite_from_dict", "DEVICE_PATTERN"]

DEVICE_PATTERN = re.compile(r"^(cpu|cuda(:\d+)?|mps)$")


def suite_from_dict(data: dict[str, Any]):
    """`SuiteConfig` from its JSON dict (lists back to tuples); unknown fields raise ConfigError."""
    from backend.study.suite import SuiteConfig

    if not isinstance(data, dict):
        raise ConfigError(f"ExperimentCellConfig.suite must be a SuiteConfig JSON object, got {type(data).__name__}")
    known = {f.name: f for f in fields(SuiteConfig)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ConfigError(f"ExperimentCellConfig.suite: unknown SuiteConfig field(s) {unknown}")
    kw = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
    return SuiteConfig(**kw)


def _require_job_fields(cfg: Any, c: str) -> None:
    """The fields every experiment job config shares: out, base, data_root, device and threads (ConfigError
    naming the class and the field)."""
    require(isinstance(cfg.out, str) and cfg.out.strip() != "", c, "out", "must be the suite folder")
    require(isinstance(cfg.base, str) and cfg.base != "", c, "base",
            "must be the suite's base identity (backend.study.suite.base_identity)")
    require(cfg.data_root is None or (isinstance(cfg.data_root, str) and cfg.data_root != ""), c, "data_root",
            f"must be a folder path or null, got {cfg.data_root!r}")
    require(cfg.device is None or (isinstance(cfg.device, str) and bool(DEVICE_PATTERN.match(cfg.device))),
            c, "device", f"must be cpu, cuda, cuda:<n>, mps or null, got {cfg.device!r}")
    require(cfg.threads is None or (isinstance(cfg.threads, int) and not isinstance(cfg.threads, bool)
                                    and cfg.threads >= 1), c, "threads",
            f"must be an integer >= 1 or null, got {cfg.threads!r}")


@dataclass(frozen=True)
class ExperimentCellConfig(JsonConfig):
    """One cell of a suite, run as a job (resumable: a re-queued attempt continues from the run's checkpoint).

    Runtime-only settings (device, threads, keep_runs) are fields because a job must say where and how it runs;
    nothing in them changes what a cell computes except the device's numerics (bf16 autocast on CUDA).
    """

    suite: dict[str, Any] = field(default_factory=dict)  # the SuiteConfig as JSON (its name names the run)
    variant: str = ""  # row label of the tables, one of the suite's variants (e.g. "repsam")
    domain: str = ""  # one of suite.domains
    seed: int = 42  # one of suite.seeds
    out: str = ""  # the suite folder (cells/, cka/, work/); absolute, on a filesystem every node sees
    data_root: str | None = None  # folder with one dataset per domain (None: built-in "toy" only)
    base: str = ""  # the suite's base-weights identity, computed once by the driver (recorded in the cell)
    device: str | None = None  # torch device ("cpu", "cuda", "cuda:1"; None: cuda when available)
    threads: int | None = None  # torch CPU threads of the cell (None: leave as is)
    keep_runs: bool = False  # keep the cell's run folder (its adapter) after the cell JSON is written

    def __post_init__(self) -> None:
        c = "ExperimentCellConfig"
        suite = suite_from_dict(self.suite)
        object.__setattr__(self, "suite", json.loads(json.dumps(asdict(suite))))  # its JSON form (lists, not tuples)
        from backend.study.suite import suite_rows

        labels = [v.label for v in suite_rows(suite)]
        require(self.variant in labels, c, "variant", f"must be one of the suite's rows {labels}, got {self.variant!r}")
        require(self.domain in suite.domains, c, "domain", f"must be one of {list(suite.domains)}, got {self.domain!r}")
        require(isinstance(self.seed, int) and not isinstance(self.seed, bool) and self.seed in suite.seeds, c, "seed",
                f"must be one of the suite's seeds {list(suite.seeds)}, got {self.seed!r}")
        _require_job_fields(self, c)
        require(isinstance(self.keep_runs, bool), c, "keep_runs", f"must be true or false, got {self.keep_runs!r}")

    @property
    def key(self) -> tuple[str, str, str, int]:
        """(suite folder, variant, domain, seed): what identifies the cell among the queue's jobs."""
        return (self.out, self.variant, self.domain, self.seed)


@dataclass(frozen=True)
class ExperimentPlansConfig(JsonConfig):
    """One domain's CKA report and rank plans of a suite (`<out>/cka/<domain>.json`), run as a job before its cells."""

    suite: dict[str, Any] = field(default_factory=dict)  # the SuiteConfig as JSON
    domain: str = ""  # one of suite.domains
    out: str = ""  # the suite folder
    data_root: str | None = None  # folder with one dataset per domain
    base: str = ""  # the suite's base-weights identity
    threads: int | None = None  # torch CPU threads of the analysis (None: leave as is)
    device: str | None = None  # torch device the encoder runs on (None: cpu)

    def __post_init__(self) -> None:
        c = "ExperimentPlansConfig"
        suite = suite_from_dict(self.suite)
        object.__setattr__(self, "suite", json.loads(json.dumps(asdict(suite))))
        require(self.domain in suite.domains, c, "domain", f"must be one of {list(suite.domains)}, got {self.domain!r}")
        _require_job_fields(self, c)


@dataclass(frozen=True)
class ExperimentLrConfig(JsonConfig):
    """One run of a suite's lr stage (`backend.study.stages.LrTrial`) as a job; its JSON lands in <out>/lr/."""

    suite: dict[str, Any] = field(default_factory=dict)  # the SuiteConfig as JSON
    method: str = ""  # a trained method of the suite (its lr representative row is trained)
    domain: str = ""  # one of suite.lr_domains (or the first domain)
    lr: float = 0.0  # the rate tried, one of the method's grid
    control_lr: float | None = None  # the positive control's chosen rate (this method's decoder); None: the control
    seed: int | None = None  # one of suite.lr_seeds (None: the suite's first seed)
    out: str = ""  # the suite folder
    data_root: str | None = None  # folder with one dataset per domain
    base: str = ""  # the suite's base-weights identity
    device: str | None = None  # torch device (None: cuda when available)
    threads: int | None = None  # torch CPU threads (None: leave as is)

    def __post_init__(self) -> None:
        c = "ExperimentLrConfig"
        suite = suite_from_dict(self.suite)
        object.__setattr__(self, "suite", json.loads(json.dumps(asdict(suite))))
        from backend.study.stages import lr_domains, lr_grid, lr_representatives

        methods = sorted(lr_representatives(suite))
        require(self.method in methods, c, "method", f"must be one of the suite's trained methods {methods}, "
                f"got {self.method!r}")
        grid = list(lr_grid(suite, self.method))
        require(isinstance(self.lr, (int, float)) and (self.lr in grid or (suite.lr_extend and 0 < self.lr < 1)),
                c, "lr", f"must be one of {self.method}'s grid {grid} (or a step past it when the suite extends its "
                f"grid), got {self.lr!r}")
        require(self.seed is None or self.seed in suite.lr_seeds, c, "seed",
                f"must be null or one of the suite's lr seeds {list(suite.lr_seeds)}, got {self.seed!r}")
        domains = list(lr_domains(suite))
        require(self.domain in domains, c, "domain", f"must be one of the lr domains {domains}, got {self.domain!r}")
        require(self.control_lr is None or (isinstance(self.control_lr, (int, float)) and 0 < self.control_lr < 1),
                c, "control_lr", f"must be null or a rate in (0, 1), got {self.control_lr!r}")
        _require_job_fields(self, c)

"""The experiment suites' definition: rows (`Variant`, `variants`), `SuiteConfig`, the named `SUITES`, and what one
cell is (its adapter, FinetuneConfig, identity and whether its record is current).

The runners build on it: `backend.study.plans` (each domain's CKA rank plans, a cell's state),
`backend.study.experiments` (in process, the CLI), `backend.study.stages` (the lr stage, kept adapters, which blocks
moved), `backend.study.cell_job` and `backend.jobs.suite_driver` (cells as jobs on local workers or Ray). Nothing
here trains.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar

from backend.config_json import JsonConfig
from backend.data.imageio import write_json
from backend.errors import ConfigError, DatasetError
from backend.models.methods import get_method

__all__ = ["Variant", "SuiteConfig", "SUITES", "variants", "suite_rows", "suite_cells", "write_suite_header",
           "suite_lrs", "base_identity", "PROJECT_SEEDS", "cell_config", "cell_adapter", "cell_key", "row_name",
           "domain_data", "current_record", "rank_strategies", "domain_seeds", "study2_rows", "PAPER_ROW",
           "CALIBRATED_ROW", "CONTROL", "LORA_ROW", "LORA_BUDGET_ROW", "BASELINES", "STUDY_BASELINES"]

PROJECT_SEEDS = (42, 123, 456, 789, 1024)


@dataclass(frozen=True)
class Variant:
    """One row of the tables: a method with its depth / edge / rank-strategy settings.

    Args:
        label: row name (unique); method: AdapterConfig.method; depth: depth fusion on;
        edge_weight: lambda; strategy: RankPlan strategy (repsam only); tables: which tables it appears in;
        rank: a fixed uniform LoRA/DoRA rank (None: matched to the RepSAM plan's encoder budget).
        budget_of: the rank strategy whose plan's encoder budget a budget-matched row is matched to.
    """

    label: str
    method: str
    depth: bool = False
    edge_weight: float = 0.5
    strategy: str = "regimes"
    tables: tuple[str, ...] = ("main",)
    rank: int | None = None
    budget_of: str = "regimes"  # LoRA/DoRA/AdaLoRA/bottleneck rows without a rank match this rule's plan budget


BASELINES = ("zero-shot", "full", "lora", "dora", "adalora", "vera", "bottleneck-adapter")
# the study's rows (the `study` design): the positive control first, then every encoder adapter
STUDY_BASELINES = ("zero-shot", "decoder-only", "full", "dora", "adalora", "vera", "bottleneck-adapter",
                   "sam-adapter-chen")  # Chen et al. 2023: added after the round-one cells, a descriptive row
DESIGNS = ("classic", "study", "study2")
# study2 (issue 34): the paper's rule verbatim and the calibrated rule, each against uniform LoRA at its own budget,
# its ranks inverted and shuffled (three permutations), proportional, the control and LoRA r 8; the edge-loss sweep
PAPER_ROW, CALIBRATED_ROW = "RepSAM (paper rule)", "RepSAM (calibrated rule)"
SHUFFLES = (1, 2, 3)  # permutation seeds of the paper plan's shuffled controls
LAMBDAS2 = (0.0, 0.25, 0.5, 1.0)  # the edge-loss sweep of study2 (paper rule + depth), a pre-specified trend test
CONTROL = "decoder-only"  # the positive control's row label (encoder frozen, the same decoder training)
LORA_ROW = "LoRA r 8"  # the study's uniform LoRA row (the pilot's adapter)
# uniform LoRA at the regimes plan's own encoder budget (the equal-budget uniform baseline of the paper's rule, whose
# 16 / 8 / 4 ranks are not scaled to LoRA r 8's budget); where the plan is uniform r 8 it is LoRA r 8 itself
LORA_BUDGET_ROW = "LoRA at plan budget"
CONTROL_METHOD = "decoder-only"  # the positive control's method (its chosen lr is every row's decoder lr)


def variants(*, main_methods: tuple[str, ...] = BASELINES, ablations: bool = True,
             lambdas: tuple[float, ...] = (0.25, 1.0), strategies: tuple[str, ...] = ("proportional", "inverted", "random"),
             design: str = "classic") -> list[Variant]:
    """The rows of a suite.

    `classic`: baselines (RGB) and RepSAM (CKA ranks + depth + edge) in `main`; baselines and RepSAM-RGB in `rgb`;
    w/o CKA, w/o depth, w/o edge, rank strategies and the lambda sweep in `ablation`.

    `study` (the issue-22 protocol): one `main` table, all RGB with the plain loss (dice + BCE, edge weight 0, as
    in the pilot) so that rows differ only in how the encoder adapts: zero-shot, decoder-only (the positive
    control), LoRA r 8, uniform LoRA at the regimes plan's budget, RepSAM-RGB (calibrated regimes plan), the same rank multiset inverted and shuffled,
    proportional, DoRA, AdaLoRA, VeRA (its own configuration), the bottleneck adapter, full fine-tuning. The
    `ablation` table (ablation domains only) adds depth, the edge loss and the lambda sweep to RepSAM-RGB.
    """
    if design not in DESIGNS:
        raise ConfigError(f"variants: design must be one of {DESIGNS}, got {design!r}")
    if design == "study2":
        return study2_rows(ablations=ablations)
    if design == "study":
        def base(m: str) -> Variant:
            return Variant(m, m, edge_weight=0.0, tables=("main",))

        out = [base(m) for m in main_methods if m in ("zero-shot", "decoder-only")]
        out.append(Variant(LORA_ROW, "lora", edge_weight=0.0, rank=8, tables=("main",)))
        out.append(Variant(LORA_BUDGET_ROW, "lora", edge_weight=0.0, rank=None, tables=("main",)))
        out.append(Variant("repsam-rgb", "repsam", edge_weight=0.0, tables=("main", "ablation")))
        names = {"inverted": "ranks: inverted", "random": "ranks: shuffled", "proportional": "ranks: proportional"}
        out += [Variant(names.get(s, f"ranks: {s}"), "repsam", edge_weight=0.0, strategy=s, tables=("main",))
                for s in strategies]
        out += [base(m) for m in main_methods if m not in ("zero-shot", "decoder-only", "lora", "repsam")]
        if ablations:
            out.append(Variant("+ depth", "repsam", depth=True, edge_weight=0.0, tables=("ablation",)))
            out.append(Variant("+ edge (lambda=0.5)", "repsam", edge_weight=0.5, tables=("ablation",)))
            out.append(Variant("repsam", "repsam", depth=True, edge_weight=0.5, tables=("ablation",)))
            out += [Variant(f"repsam lambda={lam:g}", "repsam", depth=True, edge_weight=lam, tables=("ablation",))
                    for lam in lambdas]
        return out
    out = [Variant(m, m, tables=("main", "rgb")) for m in main_methods if m != "repsam"]
    out.append(Variant("repsam", "repsam", depth=True, tables=("main", "ablation")))
    out.append(Variant("repsam-rgb", "repsam", depth=False, tables=("rgb", "ablation")))
    if ablations:
        out.append(Variant("w/o CKA (uniform LoRA)", "lora", depth=True, tables=("ablation",)))
        out.append(Variant("w/o edge", "repsam", depth=True, edge_weight=0.0, tables=("ablation",)))
        out += [Variant(f"ranks: {s}", "repsam", depth=True, strategy=s, tables=("ablation",)) for s in strategies]
        out += [Variant(f"lambda={lam:g}", "repsam", depth=True, edge_weight=lam, tables=("ablation",))
                for lam in lambdas]
    return out


def study2_rows(*, ablations: bool = True) -> list[Variant]:
    """The rows of study2 (bench/results/experiments/study2/PLAN.md), all RGB with dice + BCE in `main`:
    decoder-only, LoRA r 8, the paper rule and uniform LoRA at its budget, the calibrated rule and uniform LoRA at its
    budget, the paper plan inverted and shuffled (SHUFFLES), proportional; `ablation` (ablation domains): the paper
    rule with depth fusion at each edge-loss weight of LAMBDAS2."""
    def row(label: str, method: str, **kw: Any) -> Variant:
        return Variant(label, method, edge_weight=kw.pop("edge_weight", 0.0), tables=kw.pop("tables", ("main",)), **kw)

    out = [row(CONTROL, "decoder-only"), row(LORA_ROW, "lora", rank=8),
           row(PAPER_ROW, "repsam", strategy="paper"),
           row("LoRA at paper-rule budget", "lora", budget_of="paper"),
           row(CALIBRATED_ROW, "repsam", strategy="calibrated"),
           row("LoRA at calibrated-rule budget", "lora", budget_of="calibrated"),
           row("paper ranks inverted", "repsam", strategy="inverted:paper")]
    out += [row(f"paper ranks shuffled {k}", "repsam", strategy=f"random:paper:{k}") for k in SHUFFLES]
    out.append(row("ranks: proportional", "repsam", strategy="proportional"))
    if ablations:
        out += [row(f"paper rule + depth, lambda={lam:g}", "repsam", strategy="paper", depth=True, edge_weight=lam,
                    tables=("ablation",)) for lam in LAMBDAS2]
    return out


@dataclass
class SuiteConfig(JsonConfig):
    """One suite.

    Args:
        name: suite name (output folder); domains: dataset folder names under data_root ("toy" = built-in);
        ablation_domains: domains the ablation rows run on; seeds: run seeds (paired across methods);
        steps, batch_images, prompts_per_image: training size per cell; max_train_frames / max_eval_frames;
        weights: base weights ("embedded" / "random" / path); model: registry name; budget_rank: the uniform
        LoRA rank whose budget bounds the plans; cka_images: images per domain for the CKA; source: source-domain
        frames for the CKA ("natural" = rendered on the fly); eval_split: split every cell is evaluated on.
        design: the rows ("classic" or "study", see `variants`).
        steps_source: where `steps` comes from (recorded in suite.json; `suite_from_pilot` sets it).
        lr: every cell's learning rate when `lr_grid` is empty.
        lr_grid: learning rates tried per method on the validation split (the `lr` stage, backend.study.stages);
            empty = no lr stage. vera_lr_grid: VeRA's own (higher) range.
        lr_domains: domains of the lr stage (empty = the first domain); lr_val_frames: its validation frames.
        min_test_frames: refuse a domain whose test split has fewer frames (0 = no check).
        keep_adapter_seed: keep the trained adapters of this seed's cells in <out>/adapters/ (None = none);
        keep_rows: the rows whose adapters are kept (empty = every row).
        moved_rows: rows whose kept adapters get the paired CKA base vs adapted per block ("which blocks moved");
        moved_images: test frames per domain that analysis uses.
        image_size: the model's input side in px for every cell, the CKA and the evaluations (None = the
            architecture's own, 384 for sam-tiny); zero-shot is measured at the same size.
        domain_seeds: per domain, the seeds its main cells run (None or a missing domain: `seeds`).
        ablation_seeds: the seeds of the ablation rows (empty: the domain's seeds).
        cka_seeds: 0: the CKA draws its seeds' subsets from `cka_images` frames (they share images); N >= 1: N
            seeds of `cka_images` frames each, drawn from N x cka_images train frames and 2 N x cka_images natural
            images, so that every seed sees images no other seed sees (`independent_seeds` in the report).
        lr_seeds: the seeds of the lr stage (empty: the suite's first seed); lr_extend: when a grid's edge wins,
            try one step past it (the grid's ratio) and choose again.
        seed_major: run the cells seed by seed (every row and domain of a seed before the next seed), so a stopped
            suite holds complete pairs.
    """

    name: str
    domains: tuple[str, ...]
    ablation_domains: tuple[str, ...]
    seeds: tuple[int, ...] = PROJECT_SEEDS
    steps: int = 40
    batch_images: int = 2
    prompts_per_image: int = 8
    max_train_frames: int | None = 64
    max_eval_frames: int | None = 24
    weights: str = "embedded"
    model: str = "sam-tiny"
    budget_rank: int = 8
    cka_images: int = 16
    source: str = "natural"
    eval_split: str = "test"
    main_methods: tuple[str, ...] = BASELINES
    ablations: bool = True
    design: str = "classic"
    steps_source: str = "fixed by the suite"
    lr: float = 1e-4
    lr_grid: tuple[float, ...] = ()
    vera_lr_grid: tuple[float, ...] = ()
    lr_domains: tuple[str, ...] = ()
    lr_val_frames: int | None = 24
    min_test_frames: int = 0
    keep_adapter_seed: int | None = None
    keep_rows: tuple[str, ...] = ()
    moved_rows: tuple[str, ...] = ()
    moved_images: int = 16
    image_size: int | None = None
    domain_seeds: dict[str, tuple[int, ...]] | None = None
    ablation_seeds: tuple[int, ...] = ()
    cka_seeds: int = 0
    lr_seeds: tuple[int, ...] = ()
    lr_extend: bool = False
    seed_major: bool = False

    _tuples: ClassVar[tuple[str, ...]] = ("domains", "ablation_domains", "seeds", "main_methods", "lr_grid",
                                          "vera_lr_grid", "lr_domains", "moved_rows", "keep_rows",
                                          "ablation_seeds", "lr_seeds")

    def __post_init__(self) -> None:
        for f in ("domains", "ablation_domains", "seeds", "main_methods", "lr_grid", "vera_lr_grid", "lr_domains",
                  "moved_rows", "keep_rows", "ablation_seeds", "lr_seeds"):
            setattr(self, f, tuple(getattr(self, f)))  # JSON gives lists back
        if self.domain_seeds is not None:
            self.domain_seeds = {str(k): tuple(int(x) for x in v) for k, v in dict(self.domain_seeds).items()}
            for d, ss in self.domain_seeds.items():
                if d not in self.domains or not ss or not set(ss) <= set(self.seeds):
                    raise ConfigError(f"SuiteConfig.domain_seeds[{d!r}] = {ss}: the domain must be one of "
                                      f"{self.domains} and its seeds a non-empty subset of seeds {self.seeds}")
        for f in ("ablation_seeds", "lr_seeds"):
            if not set(getattr(self, f)) <= set(self.seeds):
                raise ConfigError(f"SuiteConfig.{f} {getattr(self, f)} must be among seeds {self.seeds}")
        if self.cka_seeds < 0:
            raise ConfigError(f"SuiteConfig.cka_seeds must be >= 0 (0: the seeds re-split cka_images), got "
                              f"{self.cka_seeds}")
        if not self.domains:
            raise ConfigError("SuiteConfig.domains must name at least one domain")
        if not set(self.ablation_domains) <= set(self.domains):
            raise ConfigError(f"SuiteConfig.ablation_domains {self.ablation_domains} must be among domains {self.domains}")
        if not set(self.lr_domains) <= set(self.domains):
            raise ConfigError(f"SuiteConfig.lr_domains {self.lr_domains} must be among domains {self.domains}")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ConfigError(f"SuiteConfig.seeds must be distinct and non-empty, got {self.seeds}")
        for f in ("steps", "batch_images", "prompts_per_image", "budget_rank", "cka_images", "moved_images"):
            if getattr(self, f) < 1:
                raise ConfigError(f"SuiteConfig.{f} must be >= 1, got {getattr(self, f)}")
        if self.design not in DESIGNS:
            raise ConfigError(f"SuiteConfig.design must be one of {DESIGNS}, got {self.design!r}")
        for f in ("lr_grid", "vera_lr_grid"):
            if any(not 0 < v < 1 for v in getattr(self, f)):
                raise ConfigError(f"SuiteConfig.{f} must hold learning rates in (0, 1), got {getattr(self, f)}")
        if not 0 < self.lr < 1:
            raise ConfigError(f"SuiteConfig.lr must be in (0, 1), got {self.lr}")
        if self.min_test_frames < 0:
            raise ConfigError(f"SuiteConfig.min_test_frames must be >= 0, got {self.min_test_frames}")
        if self.max_eval_frames is not None and self.max_eval_frames < self.min_test_frames:
            raise ConfigError(f"SuiteConfig.max_eval_frames={self.max_eval_frames} caps the test split below "
                              f"min_test_frames={self.min_test_frames}: use None (every test frame) or more")
        if self.eval_split == "val" and self.lr_grid:
            raise ConfigError("SuiteConfig.eval_split must not be the lr stage's validation split ('val')")
        if self.keep_adapter_seed is not None and self.keep_adapter_seed not in self.seeds:
            raise ConfigError(f"SuiteConfig.keep_adapter_seed {self.keep_adapter_seed} is not among seeds {self.seeds}")
        if self.moved_rows and self.keep_adapter_seed is None:
            raise ConfigError("SuiteConfig.moved_rows needs keep_adapter_seed (the analysis reads kept adapters)")
        if self.keep_rows and not set(self.moved_rows) <= set(self.keep_rows):
            raise ConfigError(f"SuiteConfig.keep_rows {self.keep_rows} must include moved_rows {self.moved_rows}")


# The study's cost on this machine (2 shared CPU cores). At sam-tiny's shipped 384 px input an evaluation measured
# 3.2 s per test frame on a loaded core and a training step several seconds: the evaluations alone (~8.4 h) would
# exceed the study's 8 CPU-hours. So the study runs at a 256 px input (the shipped weights' position embeddings
# interpolated; zero-shot is measured at 256 px too, and every table says so): the encoder's forward + backward is
# 3.5x cheaper there (2.1-2.4 s vs 8.0 s per image, one thread, same process). The pilots' 256 px runs measured
# 1.4 s/step (decoder-only) and 2.3 s/step (LoRA r 8) at 1 image x 8 prompts on a loaded core; an evaluation, with
# the metrics on each mask's bounding box (bench/bench_eval_speed.py: 1.8x), about 0.7 s per test frame (~30 s per
# cell for the ~43-frame test splits). With S steps per cell (t = 2.3 s/step):
#   main cells: 11 trained rows x 3 domains x 5 seeds = 165, each t S + 30 s; zero-shot: 15 evaluations
#   ablation cells: 5 rows x 1 domain x 5 seeds = 25, each t S + 30 s
#   lr stage: 8 trained methods x 3 learning rates x 1 seed x 1 domain = 24 runs, each t S + 17 s (24 val frames)
#   total ~ 492 S + 6,600 s. Neither pilot found a budget (LoRA never beat decoder-only beyond the seed spread up to
#   400 steps), so the study runs at the budget that fits 8 CPU-hours, S = 50 (`--steps 50`, recorded in
#   steps_source): the dry run (bench/results/experiments/study/dry_run.json) measured 1.6 s/step and 0.8 s/frame,
#   7.2 CPU-hours with the lr stage. The placeholder below is the pilot's first curve step.
STUDY_STEPS_PLACEHOLDER = 25
SUITES: dict[str, SuiteConfig] = {
    "smoke": SuiteConfig("smoke", domains=("toy",), ablation_domains=(), seeds=(42,), steps=2, batch_images=1,
                         prompts_per_image=2, max_train_frames=4, max_eval_frames=2, weights="random", cka_images=4,
                         main_methods=("zero-shot", "lora"), ablations=False, image_size=128),  # tests: fast
    "study": SuiteConfig(
        "study", domains=("textureless", "tabletop", "transparent"), ablation_domains=("transparent",),
        steps=STUDY_STEPS_PLACEHOLDER, batch_images=1, image_size=256, max_eval_frames=None, design="study",
        main_methods=STUDY_BASELINES,
        steps_source="placeholder (the pilot's first curve step; see the cost arithmetic above SUITES): set it "
                     "from pilot/pilot.json (choice.step) with suite_from_pilot once the pilot has finished",
        lr_grid=(1e-4, 3e-4, 1e-3), vera_lr_grid=(1e-3, 3e-3, 1e-2), lr_domains=("textureless",),
        min_test_frames=40, keep_adapter_seed=42, moved_rows=(LORA_ROW, "repsam-rgb"),
        keep_rows=(LORA_ROW, "repsam-rgb")),
    # round two (issue 34; bench/results/experiments/study2/PLAN.md): the rank rules where they can differ, with
    # power. 11 main rows x (10 + 10 + 5 seeds) + 4 edge-loss rows x 5 seeds on transparent = 295 cells; the lr stage
    # 3 methods x 3+ lrs x 3 domains x 2 seeds. Independent CKA: 5 seeds x 16 train frames (80) and 160 natural.
    "study2": SuiteConfig(
        "study2", domains=("textureless", "tabletop", "transparent"), ablation_domains=("transparent",),
        seeds=PROJECT_SEEDS + (2000, 2001, 2002, 2003, 2004), domain_seeds={"tabletop": PROJECT_SEEDS},
        ablation_seeds=PROJECT_SEEDS, steps=50, batch_images=1, image_size=256, max_eval_frames=None,
        design="study2", main_methods=("decoder-only",),
        steps_source="50 steps, as round one (neither pilot chose a budget; bench/results/experiments/study2/PLAN.md)",
        lr_grid=(1e-4, 3e-4, 1e-3), lr_domains=("textureless", "tabletop", "transparent"), lr_seeds=(42, 123),
        lr_extend=True, min_test_frames=40, cka_images=16, cka_seeds=5, seed_major=True),
    # 305 cells (9 rows x 6 domains x 5 seeds + 7 ablation rows x 1 domain x 5 seeds); a 40-step RepSAM+depth cell
    # on sam-tiny measured 33 s on one shared CPU thread (training + 8-frame evaluation) -> about 3 hours
    "synthetic": SuiteConfig("synthetic", domains=("tabletop", "transparent", "clutter", "bin", "sequence",
                                                   "textureless"), ablation_domains=("transparent",)),
}


def domain_data(domain: str, data_root: Path | None) -> str:
    """The dataset a suite domain names: "toy" (built in), else the folder `data_root`/`domain`.

    Raises: DatasetError when a non-toy domain has no `data_root` or its folder does not exist.
    """
    if domain == "toy":
        return "toy"
    if data_root is None:
        raise DatasetError(f"domain {domain!r} needs --data-root (a folder with one dataset per domain, e.g. the "
                           "synthetic generator's output)")
    path = data_root / domain
    if not path.is_dir():
        raise DatasetError(f"{path} does not exist: generate the synthetic domains into {data_root} first")
    return str(path)


def base_identity(suite: SuiteConfig) -> str:
    """The suite's base weights (`backend.training.model.base_identity`: random, or the weights file's sha256)."""
    from backend.models.identity import base_identity as identity

    return identity(suite.model, suite.weights, suite.image_size)


def current_record(path: Path, base: str) -> dict[str, Any] | None:
    """The JSON at `path` if it exists and was made on `base` (else None: it is redone and overwritten)."""
    if not path.exists():
        return None
    d = json.loads(path.read_text())
    return d if d.get("base") == base else None


def cell_adapter(suite: SuiteConfig, v: Variant, plans: dict[str, Any]):
    """The AdapterConfig of a row on one domain: RepSAM from the domain's plan, LoRA/DoRA at a fixed rank or
    matched to the RepSAM plan's encoder budget, AdaLoRA and the bottleneck adapter matched to it, VeRA in its
    own configuration (shared projections of a rank that fits the layer width, never budget-matched above it)."""
    from backend.models.adapters import match_budget
    from backend.training.config import AdapterConfig

    shapes = [[tuple(m) for m in blk] for blk in plans["shapes"]]
    m = get_method(v.method)
    if m.rank_plan:
        return AdapterConfig(method=v.method, ranks={int(k): r for k, r in plans["plans"][v.strategy].items()})
    if m.size_field == "rank" and v.rank is not None:
        return AdapterConfig(method=v.method, rank=v.rank)
    if m.budget_matched:
        budget = plans["budget"] if v.budget_of == "regimes" else plans["budgets"][v.budget_of]
        return match_budget(v.method, budget, shapes)
    return AdapterConfig(method=v.method)


def row_name(v: Variant) -> str:
    """A row label as a file-name part ("LoRA r 8" -> "LoRA_r_8")."""
    return v.label.replace("/", "_").replace(" ", "_").replace(":", "").replace("(", "").replace(")", "") \
        .replace("+", "plus").replace("=", "").replace(",", "")


def cell_key(cfg) -> dict[str, Any]:
    """What makes a cell's result: adapter, learning rate, steps, data caps, splits, depth and loss (a cell
    recorded with another key is redone)."""
    d = json.loads(json.dumps(cfg.to_dict()))
    keys = ("adapter", "lr", "decoder_lr", "steps", "batch_images", "max_train_frames", "max_val_frames",
            "train_split", "val_split", "depth", "loss", "prompts", "weights", "model", "image_size")
    return {k: d.get(k) for k in keys}


def cell_config(suite: SuiteConfig, v: Variant, domain: str, data: str, seed: int, plans: dict[str, Any], work: Path,
                *, lrs: dict[str, Any] | None = None):
    """The FinetuneConfig of one cell and its file-safe row name.

    Args:
        lrs: the lr stage's choice {method: {"lr": float, ...}} (`select_learning_rates`); a method missing from it
            (or lrs None) trains at `suite.lr`. When it holds the positive control's ("decoder-only"), every
            other row's mask decoder trains at that lr (`FinetuneConfig.decoder_lr`), its adapter at its own.
    """
    from backend.training.config import DepthConfig, FinetuneConfig, LossConfig, PromptConfig

    ad = cell_adapter(suite, v, plans)
    lr = float(((lrs or {}).get(v.method) or {}).get("lr", suite.lr))
    # every row's decoder trains alike: at the lr the positive control chose (its only trainable part)
    control = ((lrs or {}).get(CONTROL_METHOD) or {}).get("lr")
    decoder_lr = None if control is None or not get_method(v.method).adapts_encoder else float(control)
    safe = row_name(v)
    return FinetuneConfig(run_name=f"{safe}__{domain}__s{seed}", workspace=str(work), model=suite.model,
                          weights=suite.weights, image_size=suite.image_size, dataset=data, train_split="train",
                          val_split=suite.eval_split,
                          max_train_frames=suite.max_train_frames, max_val_frames=suite.max_eval_frames,
                          steps=suite.steps, batch_images=suite.batch_images, lr=lr, decoder_lr=decoder_lr,
                          warmup=max(1, suite.steps // 10),
                          seed=seed, ckpt_every=max(1, suite.steps // 4), log_every=max(1, suite.steps // 20),
                          adapter=ad, depth=DepthConfig(enabled=v.depth), loss=LossConfig(edge_weight=v.edge_weight),
                          prompts=PromptConfig(prompts_per_image=suite.prompts_per_image)), safe


def suite_rows(suite: SuiteConfig) -> list[Variant]:
    """The rows of `suite` (its design, baselines and ablations)."""
    return variants(main_methods=suite.main_methods, ablations=suite.ablations, design=suite.design)


def rank_strategies(rows: list[Variant]) -> set[str]:
    """The rank-plan strategies (`Variant.strategy`) that the RepSAM rows among `rows` train with: the plans a
    domain's CKA record must hold (`backend.study.plans.plan_strategies` adds what they derive from)."""
    return {r.strategy for r in rows if get_method(r.method).rank_plan}


def domain_seeds(suite: SuiteConfig, domain: str, variant: Variant | None = None) -> tuple[int, ...]:
    """The seeds `variant`'s cells run on `domain` (`domain_seeds`, `ablation_seeds` for ablation-only rows)."""
    main = (suite.domain_seeds or {}).get(domain, suite.seeds)
    if variant is not None and not set(variant.tables) & {"main", "rgb"} and suite.ablation_seeds:
        return tuple(s for s in suite.seeds if s in suite.ablation_seeds)
    return tuple(main)


def suite_cells(suite: SuiteConfig) -> list[tuple[Variant, str, int]]:
    """Every (variant, domain, seed) cell of `suite`, in the order the in-process run takes them (domain by domain,
    or seed by seed when `seed_major`)."""
    cells = [(v, d, s) for d in suite.domains for v in suite_rows(suite) for s in domain_seeds(suite, d, v)
             if set(v.tables) & {"main", "rgb"} or d in suite.ablation_domains]
    if suite.seed_major:
        order = {s: i for i, s in enumerate(suite.seeds)}
        cells.sort(key=lambda c: (order[c[2]], "main" not in c[0].tables))  # stable: domain, row order within
    return cells


def write_suite_header(suite: SuiteConfig, out: Path, base_id: str) -> list[Variant]:
    """Write <out>/suite.json (the suite, its base weights, rows and number of cells) and return the rows."""
    rows = suite_rows(suite)
    write_json(Path(out) / "suite.json", {"suite": asdict(suite), "base": base_id, "variants": [asdict(v) for v in rows],
                                          "n_cells": len(suite_cells(suite))})
    return rows


def suite_lrs(out: Path) -> dict[str, Any]:
    """The lr stage's choice recorded in <out>/lr.json ({method: {"lr", ...}}; {} before the stage has run)."""
    path = Path(out) / "lr.json"
    return dict(json.loads(path.read_text()).get("methods") or {}) if path.exists() else {}

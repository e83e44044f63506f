"""The experiment suites: methods x domains x seeds on one base model at equal trainable-parameter budgets.

    python -m backend.training.experiments --suite smoke        # 1 toy domain, 1 seed, a few steps (tests run it)
    python -m backend.training.experiments --suite synthetic --data-root datasets/synth
    python -m backend.training.experiments --suite study --workers 2             # cells as jobs on 2 local workers
    python -m backend.training.experiments --suite paper --data-root /data/bench --model sam-vit-h \
        --weights /ckpt/sam_vit_h_4b8939.pth --device cuda --executor ray --ray-address auto [--dry-run]

Per domain, RepSAM's ranks come from the measured domain CKA between the source domain (natural images) and the
domain's training frames (backend.analysis), through `plan_ranks`; every baseline's size knob is matched to the
encoder budget of that plan (`match_budget`). Each cell (variant, domain, seed) writes its own JSON under
<out>/cells/ and is skipped when present and made on the same base weights (their sha256 is recorded), so an
interrupted suite resumes, and cells of older weights are redone rather than mixed in. Tables (main, RGB-only, ablations,
significance) are written as markdown and JSON by backend.training.tables.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from backend.data.imageio import write_json
from backend.errors import ConfigError, DatasetError, JobError

__all__ = ["Variant", "SuiteConfig", "SUITES", "variants", "run_suite", "run_cell", "cell_state", "suite_cells",
           "base_identity", "PROJECT_SEEDS",
           "build_parser", "suite_from_args"]

PROJECT_SEEDS = (42, 123, 456, 789, 1024)


@dataclass(frozen=True)
class Variant:
    """One row of the tables: a method with its depth / edge / rank-strategy settings.

    Args:
        label: row name (unique); method: AdapterConfig.method; depth: depth fusion on;
        edge_weight: lambda; strategy: RankPlan strategy (repsam only); tables: which tables it appears in.
    """

    label: str
    method: str
    depth: bool = False
    edge_weight: float = 0.5
    strategy: str = "regimes"
    tables: tuple[str, ...] = ("main",)


BASELINES = ("zero-shot", "full", "lora", "dora", "adalora", "vera", "sam-adapter")


def variants(*, main_methods: tuple[str, ...] = BASELINES, ablations: bool = True,
             lambdas: tuple[float, ...] = (0.25, 1.0), strategies: tuple[str, ...] = ("proportional", "inverted", "random")
             ) -> list[Variant]:
    """Rows: baselines (RGB) and RepSAM (CKA ranks + depth + edge) in `main`; baselines and RepSAM-RGB in `rgb`;
    w/o CKA, w/o depth, w/o edge, rank strategies and the lambda sweep in `ablation`."""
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


@dataclass
class SuiteConfig:
    """One suite.

    Args:
        name: suite name (output folder); domains: dataset folder names under data_root ("toy" = built-in);
        ablation_domains: domains the ablation rows run on; seeds: run seeds (paired across methods);
        steps, batch_images, prompts_per_image: training size per cell; max_train_frames / max_eval_frames;
        weights: base weights ("embedded" / "random" / path); model: registry name; budget_rank: the uniform
        LoRA rank whose budget bounds the plans; cka_images: images per domain for the CKA; source: source-domain
        frames for the CKA ("natural" = rendered on the fly); eval_split: split every cell is evaluated on.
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

    def __post_init__(self) -> None:
        if not self.domains:
            raise ConfigError("SuiteConfig.domains must name at least one domain")
        if not set(self.ablation_domains) <= set(self.domains):
            raise ConfigError(f"SuiteConfig.ablation_domains {self.ablation_domains} must be among domains {self.domains}")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ConfigError(f"SuiteConfig.seeds must be distinct and non-empty, got {self.seeds}")
        for f in ("steps", "batch_images", "prompts_per_image", "budget_rank", "cka_images"):
            if getattr(self, f) < 1:
                raise ConfigError(f"SuiteConfig.{f} must be >= 1, got {getattr(self, f)}")


SUITES: dict[str, SuiteConfig] = {
    "smoke": SuiteConfig("smoke", domains=("toy",), ablation_domains=(), seeds=(42,), steps=2, batch_images=1,
                         prompts_per_image=2, max_train_frames=4, max_eval_frames=2, weights="random", cka_images=4,
                         main_methods=("zero-shot", "lora"), ablations=False),
    # 305 cells (9 rows x 6 domains x 5 seeds + 7 ablation rows x 1 domain x 5 seeds); a 40-step RepSAM+depth cell
    # on sam-tiny measured 33 s on one shared CPU thread (training + 8-frame evaluation) -> about 3 hours
    "synthetic": SuiteConfig("synthetic", domains=("tabletop", "transparent", "clutter", "bin", "sequence",
                                                   "textureless"), ablation_domains=("transparent",)),
}


def _domain_data(domain: str, data_root: Path | None) -> str:
    if domain == "toy":
        return "toy"
    if data_root is None:
        raise DatasetError(f"domain {domain!r} needs --data-root (a folder with one dataset per domain, e.g. the "
                           "synthetic generator's output)")
    path = data_root / domain
    if not path.is_dir():
        raise DatasetError(f"{path} does not exist: generate the synthetic domains into {data_root} first")
    return str(path)


def _source_frames(suite: SuiteConfig, n: int, size: tuple[int, int]):
    """n source frames; the synthetic natural set is rendered at `size` (height, width), the target's, so the
    analysis compares like with like (a resolution change alone moves the shallow blocks)."""
    if suite.source != "natural":
        from backend.training.data import load_frames

        return list(load_frames(suite.source, split="train", max_frames=n))
    import numpy as np

    from backend.data.synthetic.natural import render_natural

    rng = np.random.default_rng(990_777)  # a fixed natural set, apart from the pretraining seeds
    return [render_natural(rng, width=size[1], height=size[0]) for _ in range(n)]


def base_identity(suite: SuiteConfig) -> str:
    """The suite's base weights (`backend.training.model.base_identity`: random, or the weights file's sha256)."""
    from backend.models.identity import base_identity as identity

    return identity(suite.model, suite.weights)


def _current(path: Path, base: str) -> dict[str, Any] | None:
    """The JSON at `path` if it exists and was made on `base` (else None: it is redone and overwritten)."""
    if not path.exists():
        return None
    d = json.loads(path.read_text())
    return d if d.get("base") == base else None


def domain_plans(suite: SuiteConfig, domain: str, data: str, out: Path, strategies: set[str],
                 *, base_id: str | None = None) -> dict[str, Any]:
    """CKA report + RankPlans of one domain, cached in <out>/cka/<domain>.json (per base weights).

    The measured similarity (rho per block) is what is cached; the plans are recomputed from it on every call (a
    pure, cheap function), so a change to the allocation rules reaches the cells, which are redone when their
    adapter config differs from the one recorded.
    """
    path = out / "cka" / f"{domain}.json"
    base_id = base_id or base_identity(suite)
    cached = _current(path, base_id)
    from backend.analysis.report import LayerSimilarityReport

    if cached is not None and "report" in cached:
        report = LayerSimilarityReport.from_dict(cached["report"])
        shapes = [[tuple(m) for m in blk] for blk in cached["shapes"]]
    else:
        from backend.analysis.layer_shift import AnalysisConfig, domain_layer_similarity
        from backend.models.adapters import module_shapes
        from backend.training.data import load_frames
        from backend.training.model import build_base

        base = build_base(suite.model, suite.weights)
        target = list(load_frames(data, split="train", max_frames=suite.cka_images))
        # the floor needs two disjoint source parts of the target's size
        source = _source_frames(suite, 2 * suite.cka_images, target[0].rgb.shape[:2])
        n = min(len(target), len(source) // 2)
        report = domain_layer_similarity(base, source, target, config=AnalysisConfig(
            n_images=max(2, n), seeds=PROJECT_SEEDS[: max(2, min(5, n // 2))], batch_size=4))
        shapes = module_shapes(base)
    rho = report.similarity()
    from backend.analysis.allocation import plan_ranks
    from backend.models.adapters import encoder_params
    from backend.training.config import AdapterConfig

    layer_shapes = {i: {"attn.qkv": tuple(blk[0]), "attn.proj": tuple(blk[1])} for i, blk in enumerate(shapes)}
    budget = suite.budget_rank * sum(i + o for blk in shapes for i, o in blk)
    plans = {}
    for s in sorted(strategies | {"regimes"} | set((cached or {}).get("plans", {}))):
        plan = plan_ranks(report, s, budget=budget, shapes=layer_shapes, seed=0)
        plans[s] = {int(k): int(v) for k, v in plan.ranks.items()}
    repsam_budget = encoder_params(AdapterConfig(method="repsam", ranks=plans["regimes"]), shapes)
    res = {"domain": domain, "base": base_id, "rho": rho, "plans": plans, "budget": repsam_budget, "shapes": shapes,
           "shifted": report.shifted_layers(), "report": report.to_dict()}
    if json.loads(json.dumps(res)) != cached:
        write_json(path, res)
    return res


def cell_config(suite: SuiteConfig, v: Variant, domain: str, data: str, seed: int, plans: dict[str, Any], work: Path):
    """The FinetuneConfig of one cell (baselines matched to the RepSAM plan's encoder budget)."""
    from backend.models.adapters import match_budget
    from backend.training.config import AdapterConfig, DepthConfig, FinetuneConfig, LossConfig, PromptConfig

    shapes = [[tuple(m) for m in blk] for blk in plans["shapes"]]
    if v.method == "repsam":
        ad = AdapterConfig(method="repsam", ranks={int(k): r for k, r in plans["plans"][v.strategy].items()})
    elif v.method in ("lora", "dora", "adalora", "vera", "sam-adapter"):
        ad = match_budget(v.method, plans["budget"], shapes)
    else:
        ad = AdapterConfig(method=v.method)
    safe = v.label.replace("/", "_").replace(" ", "_").replace(":", "").replace("(", "").replace(")", "")
    return FinetuneConfig(run_name=f"{safe}__{domain}__s{seed}", workspace=str(work), model=suite.model,
                          weights=suite.weights, dataset=data, train_split="train", val_split=suite.eval_split,
                          max_train_frames=suite.max_train_frames, max_val_frames=suite.max_eval_frames,
                          steps=suite.steps, batch_images=suite.batch_images, warmup=max(1, suite.steps // 10),
                          seed=seed, ckpt_every=max(1, suite.steps // 4), log_every=max(1, suite.steps // 20),
                          adapter=ad, depth=DepthConfig(enabled=v.depth), loss=LossConfig(edge_weight=v.edge_weight),
                          prompts=PromptConfig(prompts_per_image=suite.prompts_per_image)), safe


def suite_cells(suite: SuiteConfig) -> list[tuple[Variant, str, int]]:
    """Every (variant, domain, seed) cell of `suite`, in the order the in-process run takes them."""
    rows = variants(main_methods=suite.main_methods, ablations=suite.ablations)
    return [(v, d, s) for d in suite.domains for v in rows for s in suite.seeds
            if set(v.tables) & {"main", "rgb"} or d in suite.ablation_domains]


def write_suite_header(suite: SuiteConfig, out: Path, base_id: str) -> list[Variant]:
    """Write <out>/suite.json (the suite, its base weights and rows) and return the rows."""
    rows = variants(main_methods=suite.main_methods, ablations=suite.ablations)
    write_json(Path(out) / "suite.json", {"suite": asdict(suite), "base": base_id, "variants": [asdict(v) for v in rows]})
    return rows


def cell_state(suite: SuiteConfig, variant: Variant, domain: str, seed: int, *, out: Path,
               data_root: Path | None = None, base_id: str | None = None):
    """(FinetuneConfig, cell JSON path, current record or None) of one cell; None = it must be (re)run.

    A record is current when it was made on `base_id` with the adapter the cell would train now (a changed rank
    plan is redone). Computes (or reads the cache of) the domain's CKA plans.
    """
    out = Path(out)
    base_id = base_id or base_identity(suite)
    data = _domain_data(domain, data_root)
    rows = variants(main_methods=suite.main_methods, ablations=suite.ablations)
    strategies = {r.strategy for r in rows if r.method == "repsam"}
    plans = domain_plans(suite, domain, data, out, strategies, base_id=base_id)
    cfg, safe = cell_config(suite, variant, domain, data, seed, plans, out / "work")
    cell = out / "cells" / f"{safe}__{domain}__s{seed}.json"
    done = _current(cell, base_id)
    if done is not None and done.get("adapter") != json.loads(json.dumps(cfg.adapter.to_dict())):
        done = None
    return cfg, cell, done


def run_cell(suite: SuiteConfig, variant: Variant, domain: str, seed: int, *, out: Path,
             data_root: Path | None = None, base_id: str | None = None, threads: int | None = None,
             device: str | None = None, keep_runs: bool = False, progress=None) -> dict[str, Any]:
    """Run one cell (or return it when its JSON is current) and write <out>/cells/<cell>.json atomically.

    A cell whose run folder holds a checkpoint (an interrupted attempt) resumes from it.

    Args:
        suite: the suite the cell belongs to; variant / domain / seed: the cell.
        out: the suite folder; data_root: folder with one dataset per domain.
        base_id: the suite's base identity (computed when None); threads: torch CPU threads; device: torch device.
        keep_runs: keep the run folder (adapter) after the cell JSON is written.
        progress: `backend.training.trainer.finetune`'s progress callback (returning False stops the run).

    Returns:
        The cell record, with "ran": True when it was computed now, False when it was already current, and
        "completed": False when `progress` stopped it (no JSON written then).
    """
    from backend.training.trainer import finetune

    out = Path(out)
    base_id = base_id or base_identity(suite)
    cfg, cell, done = cell_state(suite, variant, domain, seed, out=out, data_root=data_root, base_id=base_id)
    if done is not None:
        return {**done, "ran": False, "completed": True}  # made on these weights with this adapter
    t0 = time.time()
    res = finetune(cfg, threads=threads, device=device, progress=progress)
    if not res.completed:
        return {"variant": variant.label, "domain": domain, "seed": seed, "ran": True, "completed": False,
                "steps": res.steps_done}
    ev = res.metrics["eval"]
    for ds in ev["datasets"].values():
        ds.pop("per_instance", None)
    rec = {"variant": variant.label, "method": variant.method, "domain": domain, "seed": seed, "base": base_id,
           "tables": list(variant.tables),
           "trainable": res.trainable, "steps": res.steps_done, "seconds": round(time.time() - t0, 2),
           "adapter": cfg.adapter.to_dict(), "eval": ev}
    write_json(cell, rec)
    if not keep_runs:
        shutil.rmtree(res.run_dir, ignore_errors=True)
    return {**rec, "ran": True, "completed": True}


def run_suite(suite: SuiteConfig, *, out: Path, data_root: Path | None = None, keep_runs: bool = False,
              threads: int | None = None, device: str | None = None, log=print) -> dict[str, Any]:
    """Run every missing cell of `suite` in this process, one after another (resumable), then write the tables.

    Returns the tables' JSON. `backend.jobs.suite_driver.run_suite_jobs` runs the same cells as jobs.
    """
    from backend.training.tables import write_tables

    out = Path(out)
    base_id = base_identity(suite)
    rows = write_suite_header(suite, out, base_id)
    todo = suite_cells(suite)
    t_start = time.time()
    for i, (v, d, s) in enumerate(todo):
        t0 = time.time()
        rec = run_cell(suite, v, d, s, out=out, data_root=data_root, base_id=base_id, threads=threads,
                       device=device, keep_runs=keep_runs)
        if not rec["ran"]:
            continue
        log(f"[{i + 1}/{len(todo)}] {v.label} / {d} / seed {s}: point mIoU "
            f"{rec['eval']['overall']['point']['miou']:.3f} ({time.time() - t0:.1f} s, {time.time() - t_start:.0f} s so far)")
    return write_tables(out, suite=suite, variants=rows, base=base_id)


def build_parser() -> argparse.ArgumentParser:
    """The suite command line (shared with `backend.jobs.suite_driver`, which runs --workers N)."""
    ap = argparse.ArgumentParser(prog="python -m backend.training.experiments", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", choices=sorted(SUITES) + ["paper"], default="smoke",
                    help="a named suite; 'paper' = the paper's design on the benchmarks found under --data-root")
    ap.add_argument("--data-root", type=Path, help="folder with one dataset per domain (paper: the six benchmarks)")
    ap.add_argument("--out", type=Path, help="results folder (default bench/results/experiments/<suite>)")
    ap.add_argument("--steps", type=int, help="override the suite's steps per cell")
    ap.add_argument("--seeds", help="comma-separated seeds overriding the suite's")
    ap.add_argument("--model", help="override the base model (registry name: sam-tiny, sam-vit-b/l/h)")
    ap.add_argument("--weights", help="override the base weights (embedded / random / HF folder / Meta .pth)")
    ap.add_argument("--batch-images", type=int, help="override the images per training step (paper: 8)")
    ap.add_argument("--cka-images", type=int, help="override the images per domain of the CKA (paper: 500)")
    ap.add_argument("--methods", help="comma list of baseline rows overriding the suite's (RepSAM rows always run)")
    ap.add_argument("--no-ablations", action="store_true", help="leave the ablation rows out")
    ap.add_argument("--allow-missing", action="store_true",
                    help="paper: run on the benchmarks found under --data-root when some of the six are absent")
    ap.add_argument("--keep-runs", action="store_true", help="keep each cell's run folder (adapters)")
    ap.add_argument("--threads", type=int, help="torch CPU threads per cell")
    ap.add_argument("--device", help="torch device of every cell (cpu, cuda); with Ray, cuda reserves 1 GPU per cell")
    ap.add_argument("--workers", type=int, default=0,
                    help="0: every cell in this process (default); N: cells as jobs on N local workers, or N at once "
                         "on Ray")
    ap.add_argument("--executor", choices=("local", "ray"), default="local", help="where cell jobs run (--workers >= 1)")
    ap.add_argument("--ray-address", help="Ray cluster address (with --executor ray; default: a local Ray)")
    ap.add_argument("--workspace", default="sessions",
                    help="job store of the cell jobs (default sessions: the studio's Jobs tab shows the suite)")
    ap.add_argument("--heartbeat-timeout", type=float, default=30.0,
                    help="seconds of worker silence after which its cell is re-queued")
    ap.add_argument("--dry-run", action="store_true",
                    help="list the cells and estimate CPU/GPU hours from a measured cell; runs nothing else")
    ap.add_argument("--json", type=Path, help="with --dry-run: also write the estimate as JSON here")
    return ap


def suite_from_args(a: argparse.Namespace) -> SuiteConfig:
    """The SuiteConfig the parsed command line names (a named suite or the paper's, with the overrides)."""
    if a.suite == "paper":
        from backend.training.paper_suite import paper_design

        suite = SuiteConfig(**paper_design(a.data_root, model=a.model, weights=a.weights,
                                           allow_missing=a.allow_missing))
    else:
        suite = SUITES[a.suite]
    over: dict[str, Any] = {}
    if a.steps:
        over["steps"] = a.steps
    if a.seeds:
        over["seeds"] = tuple(int(s) for s in a.seeds.split(","))
    if a.batch_images:
        over["batch_images"] = a.batch_images
    if a.cka_images:
        over["cka_images"] = a.cka_images
    if a.methods:
        over["main_methods"] = tuple(m.strip() for m in a.methods.split(",") if m.strip())
    if a.no_ablations:
        over["ablations"] = False
    if a.weights and a.suite != "paper":
        over["weights"] = a.weights
    if a.model and a.suite != "paper":
        over["model"] = a.model
    return replace(suite, **over) if over else suite


def main(argv: list[str] | None = None) -> int:
    """CLI: run a suite in this process (default). --dry-run hands over to `python -m backend.training.estimate` and
    --workers N / --executor ray to `python -m backend.jobs.suite_driver` (the job queue is a layer above
    training), with the same arguments."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = build_parser()
    a = ap.parse_args(argv)
    import subprocess

    if a.dry_run:  # the estimate measures a cell with the trainer: its own module and process
        return subprocess.call([sys.executable, "-m", "backend.training.estimate", *argv])
    if a.workers >= 1 or a.executor == "ray":
        return subprocess.call([sys.executable, "-m", "backend.jobs.suite_driver", *argv])
    try:
        suite = suite_from_args(a)
        out = a.out or Path("bench/results/experiments") / suite.name
        run_suite(suite, out=out, data_root=a.data_root, keep_runs=a.keep_runs, threads=a.threads, device=a.device)
    except (ConfigError, DatasetError, JobError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print((out / "tables.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The study's stages around the cells (issue 22): the pilot's budget, the per-method learning rate chosen on the
validation split, the compact per-instance record a cell keeps, one seed's adapters kept, and which blocks moved.

    lr stage     <out>/lr/<method>__<domain>__lr<lr>.json (one per run, resumable), <out>/lr.json (the choice) and
                 <out>/settings.json (steps, batch and LoRA / RepSAM / decoder rates: the shipped adapters' settings)
    adapters     <out>/adapters/<row>__<domain>__s<seed>/ (run folders without checkpoints; `keep_adapter_seed`)
    moved        <out>/moved/<row>__<domain>.json: paired CKA, frozen base vs adapted, per block, on test frames

The learning rate is chosen per method (not per row: RepSAM's rank strategies share RepSAM's) from
`SuiteConfig.lr_grid` (VeRA from `vera_lr_grid`), one seed (the suite's first), on the validation split of
`lr_domains`, by the highest mean validation point mIoU (ties: the smaller lr). The test split is never read.
"""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from backend.data.imageio import write_json
from backend.errors import ConfigError
from backend.models.methods import get_method
from backend.training.config import FinetuneConfig
from backend.study.plans import suite_plans
from backend.study.suite import (CONTROL_METHOD, SuiteConfig, Variant, base_identity, cell_config, cell_key,
                                 current_record, domain_data, row_name, suite_rows)

__all__ = ["select_learning_rates", "LrTrial", "lr_grid", "lr_domains", "lr_trials", "lr_trial_config",
           "lr_trial_result", "run_lr_trial", "lr_representatives", "suite_from_pilot", "compact_eval",
           "keep_cell_adapter", "moved_blocks", "LR_RULE", "lr_rule"]

LR_RULE = ("highest mean validation point mIoU over the lr domains, one seed; ties go to the smaller lr; the "
           "positive control's lr is chosen first and trains every other row's decoder")


def lr_rule(suite: SuiteConfig) -> str:
    """The lr stage's choice rule in words, as this suite runs it."""
    if not suite.lr_seeds and not suite.lr_extend:
        return LR_RULE
    n = len(suite.lr_seeds) or 1
    return (f"highest mean validation point mIoU over the lr domains and {n} seed{'s' if n > 1 else ''}; ties go to "
            "the smaller lr" + ("; when an edge of the grid wins, one step past it (the grid's ratio) is tried and "
                                "the choice made again" if suite.lr_extend else "") +
            "; the positive control's lr is chosen first and trains every other row's decoder")


def suite_from_pilot(suite: SuiteConfig, pilot_json: Path, *, steps: int | None = None) -> SuiteConfig:
    """`suite` with `steps` set to the pilot's chosen budget (`choice.step` of pilot.json) and `steps_source`
    saying so.

    Args:
        steps: a budget the user chose (`--steps`). Over a pilot that chose a budget it wins; over one that chose
            none it is the only way to run (the suite records that the pilot separated nothing, so every table
            says the rank comparisons cannot be read unless an encoder row beats the positive control).

    Raises: ConfigError for a missing, still running, or other-size pilot, and for a pilot that chose no budget
        when `steps` is not given.
    """
    path = Path(pilot_json)
    if not path.exists():
        raise ConfigError(f"{path} does not exist: run the pilot first (python -m backend.study.pilot)")
    pilot = json.loads(path.read_text())
    pc = pilot.get("config") or {}
    for f in ("image_size", "batch_images"):
        if f in pc and pc[f] != getattr(suite, f):
            raise ConfigError(f"{path} ran with {f}={pc[f]} but the suite trains with {f}={getattr(suite, f)}: a "
                              "budget in steps only transfers between runs of the same input size and batch; rerun "
                              "the pilot with the suite's settings or change the suite")
    if pilot.get("complete") is False:
        raise ConfigError(f"{path} is a pilot still running (not every curve is done): its choice may change; "
                          "let it finish (python -m backend.study.pilot resumes)")
    choice = pilot.get("choice") or {}
    step = choice.get("step")
    rule = choice.get("rule", "no rule recorded")
    if not step and steps is None:
        raise ConfigError(f"{path} chose no budget: {rule} never held on its grid, so the study cannot tell encoder "
                          "adapters from decoder training at these budgets. To measure every row against the "
                          "control anyway, give the budget yourself (--steps N); the suite records that the pilot "
                          "chose none")
    if not step:
        return replace(suite, steps=int(steps), steps_source=(
            f"--steps {steps} given: the pilot {path} chose no budget ({rule} never held on its grid), so the rank "
            "comparisons cannot be read unless an encoder row beats decoder-only"))
    if steps is not None and int(steps) != int(step):
        return replace(suite, steps=int(steps), steps_source=f"--steps {steps} given over the pilot {path}'s "
                                                             f"choice of {step} ({rule})")
    return replace(suite, steps=int(step), steps_source=f"{path}: choice.step = {step} ({rule})")


def compact_eval(ev: dict[str, Any]) -> dict[str, Any]:
    """A cell's evaluation as stored: the scores, plus per instance only the point / box IoU and frame index
    (what the paired frame bootstrap of backend.study.tables needs), as short lists."""
    for ds in ev["datasets"].values():
        per = ds.pop("per_instance", None) or {}
        if "frame" in per:
            ds["instances"] = {"frame": per["frame"], "point_iou": [round(x, 4) for x in per["point_iou"]],
                               "box_iou": [round(x, 4) for x in per["box_iou"]]}
    return ev


def keep_cell_adapter(suite: SuiteConfig, run_dir: Path, out: Path, name: str, seed: int) -> Path | None:
    """Copy a finished cell's run folder (config, adapter, depth head, metrics; no checkpoints) to
    <out>/adapters/<name> (name "<row_name>__<domain>__s<seed>") when `seed` is the suite's `keep_adapter_seed`
    and the row is among `keep_rows` (empty = every row); returns the copy (None otherwise)."""
    if suite.keep_adapter_seed is None or seed != suite.keep_adapter_seed:
        return None
    rows = {row_name(v) for v in suite_rows(suite) if not suite.keep_rows or v.label in suite.keep_rows}
    if name.rsplit("__", 2)[0] not in rows:
        return None
    dst = Path(out) / "adapters" / name
    tmp = dst.with_name(dst.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(run_dir, tmp, ignore=shutil.ignore_patterns("checkpoint*", "ckpt*", "*.pt", "optim*"))
    shutil.rmtree(dst, ignore_errors=True)
    tmp.replace(dst)
    return dst


def lr_representatives(suite: SuiteConfig) -> dict[str, Variant]:
    """The row whose config each trained method's lr is chosen with: per method the first main-table row
    without depth (RepSAM: the regimes plan); zero-shot trains nothing and has none."""
    reps: dict[str, Variant] = {}
    for v in sorted(suite_rows(suite), key=lambda r: (r.depth, r.strategy != "regimes", "main" not in r.tables)):
        if get_method(v.method).trains:
            reps.setdefault(v.method, v)
    return reps


@dataclass(frozen=True)
class LrTrial:
    """One run of the lr stage: `method`'s representative row on `domain`'s validation split at `lr`.

    `control_lr` is the positive control's chosen rate, at which this method's mask decoder trains (None for the
    control itself, whose trials run first). `seed`: the trial's seed (one of `SuiteConfig.lr_seeds`)."""

    method: str
    domain: str
    lr: float
    control_lr: float | None = None
    seed: int | None = None  # None: the suite's first seed (round one's single-seed stage)

    @property
    def name(self) -> str:
        """The trial's run and file name: "<method>__<domain>__lr<lr>" (+ "__s<seed>" with the stage's own seeds)."""
        return f"{self.method}__{self.domain}__lr{self.lr:g}" + ("" if self.seed is None else f"__s{self.seed}")

    def run_seed(self, suite: SuiteConfig) -> int:
        """The seed the trial trains with: its own, or the suite's first (round one's single-seed stage)."""
        return suite.seeds[0] if self.seed is None else self.seed


def lr_grid(suite: SuiteConfig, method: str) -> tuple[float, ...]:
    """The learning rates the lr stage tries for `method`: `vera_lr_grid` for VeRA when set, else `lr_grid`."""
    return suite.vera_lr_grid if get_method(method).high_lr and suite.vera_lr_grid else suite.lr_grid


def lr_domains(suite: SuiteConfig) -> tuple[str, ...]:
    """The domains whose validation splits the lr stage trains on (`lr_domains`; empty: the suite's first)."""
    return tuple(suite.lr_domains or suite.domains[:1])


def lr_trials(suite: SuiteConfig, method: str, grid: tuple[float, ...] | None = None,
              control_lr: float | None = None) -> list[LrTrial]:
    """The lr stage's trials of `method`: each rate of `grid` (default: `lr_grid`) on each lr domain with each of
    the stage's seeds (`lr_seeds`; none: the suite's first seed), its decoder at `control_lr` (never for the
    control itself)."""
    seeds: tuple[int | None, ...] = tuple(suite.lr_seeds) or (None,)
    return [LrTrial(method, d, lr, None if method == CONTROL_METHOD else control_lr, s)
            for lr in (lr_grid(suite, method) if grid is None else grid) for d in lr_domains(suite) for s in seeds]


def lr_trial_config(suite: SuiteConfig, trial: LrTrial, *, out: Path, data_root: Path | None,
                    base_id: str | None = None) -> tuple[FinetuneConfig, Path]:
    """The trial's FinetuneConfig (a cell's config on the validation split, seed `suite.seeds[0]`) and the JSON path
    its result is written to (<out>/lr/<method>__<domain>__lr<lr>.json)."""
    out = Path(out)
    base_id = base_id or base_identity(suite)
    reps = lr_representatives(suite)
    if trial.method not in reps:
        raise ConfigError(f"the lr stage has no method {trial.method!r}; the suite trains {sorted(reps)}")
    data = domain_data(trial.domain, data_root)
    plans = suite_plans(suite, trial.domain, out=out, data_root=data_root, base_id=base_id)
    lrs: dict[str, Any] = {trial.method: {"lr": trial.lr}}
    if trial.control_lr is not None and trial.method != CONTROL_METHOD:
        lrs[CONTROL_METHOD] = {"lr": trial.control_lr}
    seed = trial.run_seed(suite)
    cfg, _ = cell_config(suite, reps[trial.method], trial.domain, data, seed, plans, out / "lr" / "work", lrs=lrs)
    cfg = replace(cfg, run_name=trial.name, val_split="val", max_val_frames=suite.lr_val_frames)
    return cfg, out / "lr" / f"{trial.name}.json"


def lr_trial_result(suite: SuiteConfig, trial: LrTrial, *, out: Path, data_root: Path | None,
                    base_id: str | None = None) -> dict[str, Any] | None:
    """The trial's result if it is current (made on these weights with this config), else None."""
    base_id = base_id or base_identity(suite)
    cfg, path = lr_trial_config(suite, trial, out=out, data_root=data_root, base_id=base_id)
    done = current_record(path, base_id)
    return done if done is not None and done.get("config") == cell_key(cfg) else None


def run_lr_trial(suite: SuiteConfig, trial: LrTrial, *, out: Path, data_root: Path | None,
                 base_id: str | None = None, threads: int | None = None, device: str | None = None,
                 progress=None, log=print) -> dict[str, Any] | None:
    """Run one trial (resumable from its run's checkpoint; skipped when current) and write its JSON atomically.

    Returns: the record {"method", "row", "domain", "seed", "lr", "val_point_miou", ...}; None when `progress`
    stopped the run (its checkpoint is written; running the trial again continues it).
    """
    from backend.training.trainer import finetune

    base_id = base_id or base_identity(suite)
    done = lr_trial_result(suite, trial, out=out, data_root=data_root, base_id=base_id)
    if done is not None:
        return done
    cfg, path = lr_trial_config(suite, trial, out=out, data_root=data_root, base_id=base_id)
    res = finetune(cfg, threads=threads, device=device, progress=progress)
    if not res.completed:
        return None
    ov = res.metrics["eval"]["overall"]
    done = {"method": trial.method, "row": lr_representatives(suite)[trial.method].label, "domain": trial.domain,
            "seed": trial.run_seed(suite), "lr": trial.lr, "base": base_id, "split": "val", "config": cell_key(cfg),
            "val_point_miou": ov["point"]["miou"], "val_box_miou": ov["box"]["miou"]}
    write_json(path, done)
    shutil.rmtree(res.run_dir, ignore_errors=True)
    log(f"[lr] {trial.method} / {trial.domain} / lr {trial.lr:g}: val point mIoU {done['val_point_miou']:.3f}")
    return done


RunTrials = Callable[[list[LrTrial]], None]  # runs the given trials (in this process, or as jobs) and returns


def select_learning_rates(suite: SuiteConfig, *, out: Path, data_root: Path | None, threads: int | None = None,
                          device: str | None = None, log=print, run_trials: RunTrials | None = None) -> dict[str, Any]:
    """Run the lr stage (resumable) and return {method: {"lr", "grid": {lr: val mIoU}, "row"}}; {} without a grid.

    Two waves: the positive control's trials, then every other method's (whose decoders train at the control's
    chosen rate). The trials of a wave missing a current result go to `run_trials` together (default: one after
    another in this process; the job driver runs them as parallel `experiment_lr` jobs). Each result is written to
    <out>/lr/ at once and the choice to <out>/lr.json.
    """
    if not suite.lr_grid:
        return {}
    out = Path(out)
    base_id = base_identity(suite)
    domains = lr_domains(suite)
    reps = lr_representatives(suite)
    methods = sorted(reps, key=lambda m: m != CONTROL_METHOD)
    waves = [[m for m in methods if m == CONTROL_METHOD], [m for m in methods if m != CONTROL_METHOD]]

    def in_process(trials: list[LrTrial]) -> None:
        for t in trials:
            run_lr_trial(suite, t, out=out, data_root=data_root, base_id=base_id, threads=threads, device=device,
                         log=log)

    seeds: tuple[int | None, ...] = tuple(suite.lr_seeds) or (None,)

    def run_pending(trials: list[LrTrial]) -> dict[LrTrial, dict[str, Any]]:
        pending = [t for t in trials if lr_trial_result(suite, t, out=out, data_root=data_root, base_id=base_id) is None]
        if pending:
            (run_trials or in_process)(pending)
        results = {t: lr_trial_result(suite, t, out=out, data_root=data_root, base_id=base_id) for t in trials}
        missing = [t for t, r in results.items() if r is None]
        if missing:
            raise ConfigError("the lr stage's runs " + ", ".join(f"{t.method} / {t.domain} / lr {t.lr:g}"
                              for t in missing) + " did not finish; run the suite again to resume them")
        return results  # type: ignore[return-value]

    def curve(m: str, grid: tuple[float, ...], results: dict[LrTrial, dict[str, Any]], control_lr) -> dict[float, float]:
        scores = {}
        for lr in grid:
            vals = [float(results[t]["val_point_miou"]) for t in lr_trials(suite, m, (lr,), control_lr)]
            mean = sum(vals) / len(vals)
            scores[lr] = mean if math.isfinite(mean) else -math.inf
        return scores

    choice: dict[str, Any] = {}
    for wave in waves:
        control_lr = choice.get(CONTROL_METHOD, {}).get("lr")
        grids = {m: tuple(lr_grid(suite, m)) for m in wave}
        results = run_pending([t for m in wave for t in lr_trials(suite, m, grids[m], control_lr)])
        extended: dict[str, list[float]] = {m: [] for m in wave}
        if suite.lr_extend:  # one step past a winning edge (the grid's own ratio), once per edge
            ext = {}
            for m in wave:
                g = sorted(grids[m])
                sc = curve(m, tuple(g), results, control_lr)
                best = max(g, key=lambda lr: (sc[lr], -lr))
                if len(g) >= 2 and best == g[0]:
                    ext[m] = float(f"{g[0] * g[0] / g[1]:.3g}")
                elif len(g) >= 2 and best == g[-1]:
                    ext[m] = float(f"{g[-1] * g[-1] / g[-2]:.3g}")
            if ext:
                results.update(run_pending([t for m, lr in ext.items()
                                            for t in lr_trials(suite, m, (lr,), control_lr)]))
                for m, lr in ext.items():
                    grids[m] = tuple(sorted(grids[m] + (lr,)))
                    extended[m].append(lr)
        for m in wave:
            grid = grids[m]
            scores = curve(m, grid, results, control_lr)
            best = max(grid, key=lambda lr: (scores[lr], -lr))
            per_seed = {f"{lr:g}": {str(s if s is not None else suite.seeds[0]):
                                    [float(results[LrTrial(m, d, lr, None if m == CONTROL_METHOD else control_lr, s)]
                                           ["val_point_miou"]) for d in domains] for s in seeds} for lr in grid}
            edge = best in (min(grid), max(grid)) and len(grid) > 1
            choice[m] = {"lr": best, "grid": {f"{lr:g}": scores[lr] for lr in grid}, "row": reps[m].label,
                         "curve": per_seed, "extended": extended[m], "edge_wins": edge}
    write_json(out / "lr.json", {"base": base_id, "split": "val", "domains": list(domains), "seed": suite.seeds[0],
                                 "seeds": [s if s is not None else suite.seeds[0] for s in seeds],
                                 "extend": suite.lr_extend, "steps": suite.steps, "rule": lr_rule(suite),
                                 "methods": choice})
    if {"lora", "repsam"} <= set(choice):  # what the shipped adapters train with (scripts/train_shipped_adapters.py)
        write_json(out / "settings.json", {
            "steps": suite.steps, "batch_images": suite.batch_images, "image_size": suite.image_size,
            "lr": {m: choice[m]["lr"] for m in ("lora", "repsam")},
            "decoder_lr": choice.get(CONTROL_METHOD, {}).get("lr"),
            "source": f"{suite.name} suite: steps from {suite.steps_source or 'the suite'}; learning rates from "
                      f"lr.json ({lr_rule(suite)})"})
    return choice


def moved_blocks(suite: SuiteConfig, *, out: Path, data_root: Path | None, threads: int | None = None,
                 device: str | None = None, base: str | None = None, log=print) -> dict[str, Any]:
    """Paired CKA between the frozen base and each kept adapter of `suite.moved_rows`, per block, on up to
    `moved_images` test frames of every domain: which blocks the adaptation moved (1 - CKA). Cached per row and
    domain in <out>/moved/ (redone when the kept run's config changes). Returns {"<row>__<domain>": record}."""
    if not suite.moved_rows:
        return {}
    import torch

    from backend.analysis.layer_shift import AnalysisConfig, paired_layer_similarity
    from backend.training.data import load_frames
    from backend.training.model import build_base
    from backend.training.run import load_run

    if threads:
        torch.set_num_threads(threads)
    out = Path(out)
    base = base or base_identity(suite)
    rows = {v.label: v for v in suite_rows(suite)}
    missing = [r for r in suite.moved_rows if r not in rows]
    if missing:
        raise ConfigError(f"SuiteConfig.moved_rows names rows {missing} that the suite does not have")
    res: dict[str, Any] = {}
    for d in suite.domains:
        frames = None
        for label in suite.moved_rows:
            name = f"{row_name(rows[label])}__{d}"
            run = out / "adapters" / f"{name}__s{suite.keep_adapter_seed}"
            if not (run / "config.json").exists():
                log(f"[moved] {name}: no kept adapter at {run} (its cell has not run yet)")
                continue
            run_cfg = json.loads((run / "config.json").read_text())
            path = out / "moved" / f"{name}.json"
            done = current_record(path, base)
            if done is None or done.get("run_config") != run_cfg:
                if frames is None:
                    frames = list(load_frames(domain_data(d, data_root), split=suite.eval_split,
                                              max_frames=suite.moved_images))
                adapted = load_run(run, device=device or "cpu")
                ref = build_base(suite.model, suite.weights, image_size=suite.image_size).to(device or "cpu").eval()
                report = paired_layer_similarity(ref, adapted.sam, frames, config=AnalysisConfig(
                    measure="paired", n_images=max(2, len(frames)), seeds=(0,), batch_size=4, floor=False))
                done = {"row": label, "domain": d, "seed": suite.keep_adapter_seed, "base": base,
                        "run_config": run_cfg, "n_images": len(frames), "split": suite.eval_split,
                        "cka": {int(k): float(v) for k, v in report.similarity().items()}, "report": report.to_dict()}
                write_json(path, done)
                log(f"[moved] {name}: least similar block {min(done['cka'], key=done['cka'].get)}")
            res[name] = done
    return res

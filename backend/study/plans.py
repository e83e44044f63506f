"""Each domain's CKA report and rank plans (cached in <out>/cka/), and a cell's state built on them.

The measured layer similarity is what is cached, per base weights; the plans are recomputed from it on every call,
so a change to the allocation rules reaches the cells (a cell is redone when its adapter differs from the one it
recorded: `cell_state`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from backend.data.imageio import write_json
from backend.errors import ConfigError, DatasetError
from backend.study.suite import (PROJECT_SEEDS, SuiteConfig, Variant, base_identity, cell_config, cell_key,
                                 current_record, domain_data, rank_strategies, suite_lrs, suite_rows)

__all__ = ["split_size", "plans_path", "cached_plans", "plan_strategies", "uniform_budget", "domain_plans",
           "suite_plans", "domain_target_floor", "cell_state"]


def split_size(data: str, split: str) -> int:
    """Number of frames in `split` of a dataset root (or the toy domain), without reading them."""
    from backend.training.data import TOY_SPLITS

    if data == "toy" or data.startswith("toy:"):
        return int(data.split(":", 1)[1]) if ":" in data else TOY_SPLITS[split][1]
    from backend.data import open_dataset

    return len(open_dataset(data, None, split=split))


def plans_path(out: Path, domain: str) -> Path:
    """Where a suite folder caches one domain's CKA report and plans: <out>/cka/<domain>.json."""
    return Path(out) / "cka" / f"{domain}.json"


def cached_plans(out: Path, domain: str, base_id: str) -> dict[str, Any] | None:
    """The domain's cached record when it was measured on `base_id` and holds its CKA report (else None: the CKA
    is measured again, by `domain_plans` or an `experiment_plans` job)."""
    record = current_record(plans_path(out, domain), base_id)
    return record if record is not None and "report" in record else None


def plan_strategies(strategies: set[str]) -> set[str]:
    """Every plan a domain's record holds for rows of `strategies` (`Variant.strategy`): those, the rules that a
    permutation (`inverted:paper`, `random:paper:1`) permutes, and `regimes`, whose budget the classic and study
    designs' budget-matched rows are matched to."""
    bases = {s.split(":")[1] for s in strategies if ":" in s}  # the rules the permutations permute
    return set(strategies) | bases | {"regimes"}


def uniform_budget(shapes: list[list[tuple[int, int]]], rank: int) -> int:
    """The encoder budget that bounds a suite's plans: trainable parameters of uniform LoRA at `rank` on every
    block's adapted linears (rank x (in + out) summed, `backend.models.adapters.encoder_params`).

    Args:
        shapes: per block, the (in, out) features of its adapted linears (`module_shapes`).
    """
    from backend.models.adapters import encoder_params
    from backend.training.config import AdapterConfig

    return encoder_params(AdapterConfig(method="lora", rank=rank), shapes)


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


def domain_plans(suite: SuiteConfig, domain: str, data: str, out: Path, strategies: set[str],
                 *, base_id: str | None = None, device: str | None = None) -> dict[str, Any]:
    """CKA report + RankPlans of one domain, cached in <out>/cka/<domain>.json (per base weights).

    `device`: where the encoder runs when the report is not cached ("cuda" for a ViT-H's 500-image CKA; None: cpu).

    The measured similarity (rho per block) is what is cached; the plans are recomputed from it on every call (a
    pure, cheap function), so a change to the allocation rules reaches the cells, which are redone when their
    adapter config differs from the one recorded.
    """
    path = plans_path(out, domain)
    n_test = split_size(data, suite.eval_split)
    if n_test < suite.min_test_frames:
        raise DatasetError(f"{data}: its {suite.eval_split!r} split has {n_test} frames, fewer than the suite's "
                           f"min_test_frames={suite.min_test_frames}; render more test frames (the study's CIs need "
                           "them), do not lower the bar")
    base_id = base_id or base_identity(suite)
    cached = current_record(path, base_id)  # its plans are recomputed, and an unchanged record is not rewritten
    measured = cached_plans(out, domain, base_id)
    from backend.analysis.report import LayerSimilarityReport

    if measured is not None:
        report = LayerSimilarityReport.from_dict(measured["report"])
        shapes = [[tuple(m) for m in blk] for blk in measured["shapes"]]
    else:
        from backend.analysis.layer_shift import AnalysisConfig, domain_layer_similarity
        from backend.models.adapters import module_shapes
        from backend.training.data import load_frames
        from backend.training.model import build_base

        base = build_base(suite.model, suite.weights, image_size=suite.image_size).to(device or "cpu")
        if suite.cka_seeds:  # independent seeds: each draws its own train frames and its own two natural halves
            from backend.analysis.layer_shift import seeds_for

            k, n = suite.cka_seeds, suite.cka_images
            target = list(load_frames(data, split="train", max_frames=n * k))
            if len(target) < n * k:
                raise DatasetError(f"{data}: the CKA's {k} independent seeds of {n} frames need {n * k} train frames, "
                                   f"the train split has {len(target)}; render more train frames (never use test)")
            source = _source_frames(suite, 2 * n * k, target[0].rgb.shape[:2])
            report = domain_layer_similarity(base, source, target, config=AnalysisConfig(
                n_images=n, seeds=seeds_for(k), batch_size=4))
            if not report.config.get("independent_seeds"):
                raise ConfigError(f"{domain}: the CKA's seeds are not independent ({report.notes}); this is a bug")
        else:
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
    budget = uniform_budget(shapes, suite.budget_rank)
    plans = {}
    for s in sorted(plan_strategies(strategies) | set((cached or {}).get("plans", {}))):
        plan = plan_ranks(report, s, budget=budget, shapes=layer_shapes, seed=0)
        plans[s] = {int(k): int(v) for k, v in plan.ranks.items()}
    repsam_budget = encoder_params(AdapterConfig(method="repsam", ranks=plans["regimes"]), shapes)
    res = {"domain": domain, "base": base_id, "rho": rho, "plans": plans, "budget": repsam_budget, "shapes": shapes,
           "shifted": report.shifted_layers(), "report": report.to_dict(), "test_frames": n_test}
    rules = sorted(plan_strategies(strategies) & {"paper", "calibrated"})
    if rules:  # the encoder budget of each rule's plan (what its budget-matched LoRA row is matched to)
        res["budgets"] = {r: encoder_params(AdapterConfig(method="repsam", ranks=plans[r]), shapes) for r in rules}
    if json.loads(json.dumps(res)) != cached:
        write_json(path, res)
    return res


def suite_plans(suite: SuiteConfig, domain: str, *, out: Path, data_root: Path | None, base_id: str | None = None,
                device: str | None = None) -> dict[str, Any]:
    """`domain_plans` of one of the suite's domains with every plan its rows use (`rank_strategies`), its data
    found under `data_root` (`domain_data`). What every stage reads before training a cell of that domain."""
    return domain_plans(suite, domain, domain_data(domain, data_root), out, rank_strategies(suite_rows(suite)),
                        base_id=base_id, device=device)


def domain_target_floor(suite: SuiteConfig, domain: str, data: str, out: Path, *, base_id: str | None = None,
                        device: str | None = None) -> dict[str, Any]:
    """The target-vs-target floor of one domain (`backend.analysis.target_floor`: scene-disjoint halves of its train
    split, `cka_images` frames per half, the CKA's seeds), cached in <out>/cka/<domain>__target_floor.json per base
    weights. A diagnostic beside the plans (no rule reads it)."""
    path = out / "cka" / f"{domain}__target_floor.json"
    base_id = base_id or base_identity(suite)
    cached = current_record(path, base_id)
    if cached is not None:
        return cached
    from backend.analysis.layer_shift import seeds_for
    from backend.analysis.target_floor import target_floor
    from backend.training.data import load_frames
    from backend.training.model import build_base

    base = build_base(suite.model, suite.weights, image_size=suite.image_size).to(device or "cpu")
    frames = load_frames(data, split="train", max_frames=None)  # lazy: read as the halves need them
    res = {"domain": domain, "base": base_id, "split": "train",
           **target_floor(base, frames, n_images=suite.cka_images, seeds=seeds_for(max(2, suite.cka_seeds or 5)))}
    write_json(path, res)
    return res


def cell_state(suite: SuiteConfig, variant: Variant, domain: str, seed: int, *, out: Path,
               data_root: Path | None = None, base_id: str | None = None, lrs: dict[str, Any] | None = None):
    """(FinetuneConfig, cell JSON path, current record or None) of one cell; None = it must be (re)run.

    A record is current when it was made on `base_id` with the config the cell would train now (`cell_key`:
    adapter, learning rate, steps, data, depth, loss; a changed rank plan or lr is redone). Computes (or reads the
    cache of) the domain's CKA plans. `lrs`: the lr stage's choice (default: <out>/lr.json when it exists).
    """
    out = Path(out)
    base_id = base_id or base_identity(suite)
    data = domain_data(domain, data_root)
    plans = suite_plans(suite, domain, out=out, data_root=data_root, base_id=base_id)
    cfg, safe = cell_config(suite, variant, domain, data, seed, plans, out / "work",
                            lrs=suite_lrs(out) if lrs is None else lrs)
    cell = out / "cells" / f"{safe}__{domain}__s{seed}.json"
    done = current_record(cell, base_id)
    if done is not None and done.get("config") != cell_key(cfg):
        done = None
    return cfg, cell, done

"""A grasping evaluation spread over the job queue: one `grasp_shard` job per (scenario, model, seed).

    python -m backend.grasping --models oracle,box-only,sam-tiny --scenario all --executor ray --ray-address auto
    python -m backend.grasping ... --executor local --workers 4

Each shard runs `run_evaluation` for one model and one seed into `<out>/shards/<model>__s<seed>/` (its own
trials.jsonl, so no two processes append to one file, and a re-queued shard resumes its trials). The driver is the
only writer of `<out>/trials.jsonl`: it merges each landed shard's records there (records already present are not
added twice), and the report (`grasping.json`, `grasping.md`) is built from the merged records exactly as the
in-process runner builds it. Shards whose trials are all in `<out>/trials.jsonl` are not submitted again.
"""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

from backend.errors import JobError
from backend.grasping.config import GraspEvalConfig
from backend.grasping.report import GraspReport

__all__ = ["run_sharded", "run_sharded_many", "shard_dir", "run_shard", "check_models"]


def shard_dir(out: Path, model: str, seed: int) -> Path:
    """`<out>/shards/<model as a file name>__s<seed>/`."""
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", model).strip("_") or "model"
    return Path(out) / "shards" / f"{safe}__s{seed}"


def check_models(models, ctx) -> None:
    """Every model row of a grasping job is a built-in, a registry name, or a path under the worker's model roots."""
    from backend.models.confine import check_model_path, model_roots

    for m in models:
        if m not in ("oracle", "box-only"):
            check_model_path(m, model_roots(ctx.workspace, ctx.model_roots))


def run_shard(config, ctx) -> dict[str, Any]:
    """Run function of the `grasp_shard` kind: the shard's trials into its folder, resumably."""
    from backend.grasping.runner import run_evaluation

    def progress(done: int, total: int, msg: str) -> None:
        ctx.progress(done / max(total, 1), step=done, message=msg)

    out = ctx.out_dir(config.out)  # inside the workspace or the worker's --out-root, checked before writing
    check_models(config.eval.models, ctx)
    rep = run_evaluation(config.eval, out_dir=str(out), progress=progress, show_bar=False, device=config.device,
                         should_stop=ctx.cancelled)
    ctx.raise_if_cancelled()
    return {"model": config.eval.models[0], "seed": config.eval.seeds[0], "complete": rep.complete,
            "out": config.out}


def _merge(cfg: GraspEvalConfig, out: Path, shard: Path, identities: dict[str, str], fp: str) -> int:
    from backend.grasping.runner import _append_line, _end_torn_line, load_records

    jsonl = out / "trials.jsonl"
    _end_torn_line(jsonl)
    have = load_records(jsonl, fingerprint=fp, scenario=cfg.scenario, identities=identities)
    new = load_records(shard / "trials.jsonl", fingerprint=fp, scenario=cfg.scenario, identities=identities)
    added = 0
    for key in sorted(new):
        if key not in have:
            _append_line(jsonl, new[key])
            added += 1
    return added


def run_sharded(cfg: GraspEvalConfig, *, out_dir: str | Path, **options: Any) -> GraspReport:
    """Run (or resume) one evaluation as one job per (model, seed); see `run_sharded_many` for the options."""
    return run_sharded_many([(cfg, Path(out_dir))], **options)[0]


def run_sharded_many(evaluations: list[tuple[GraspEvalConfig, Path]], *, executor: str = "local", workers: int = 2,
                     workspace: str | Path = "sessions", ray_address: str | None = None, device: str = "cpu",
                     heartbeat_timeout: float = 30.0, poll_interval: float = 0.5, timeout_s: float | None = None,
                     log: Callable[[str], None] = print) -> list[GraspReport]:
    """Run (or resume) evaluations (e.g. one per scenario) as one job per (scenario, model, seed), all on one pool.

    Args:
        evaluations: (config, results folder) pairs; each folder gets trials.jsonl, grasping.json/.md, shards/.
        executor: "local" (worker processes) or "ray"; workers: local processes, or shards at once on Ray.
        workspace: job store of the shard jobs; device: torch device of the models (one GPU per shard on CUDA).
        timeout_s: give up waiting after this long (None: wait for every shard).

    Returns:
        Per evaluation, the report over every record of its configuration in its folder (as `run_evaluation`
        returns it). Raises JobError when a shard failed (the others are merged and kept).
    """
    from backend.grasping.runner import config_fingerprint, load_records, run_evaluation
    from backend.grasping.segmenters import model_identity
    from backend.jobs.client import JobQueue
    from backend.jobs.pool import serve_until_done, start_pool

    plans = []
    for cfg, out_dir in evaluations:
        out = Path(out_dir).resolve()
        out.mkdir(parents=True, exist_ok=True)
        fp = config_fingerprint(cfg.trial)
        identities = {m: model_identity(m) for m in cfg.models}
        done = load_records(out / "trials.jsonl", fingerprint=fp, scenario=cfg.scenario, identities=identities)
        shards = [(m, s) for m in cfg.models for s in cfg.seeds
                  if any((m, s, t) not in done for t in range(cfg.trials))]
        plans.append((cfg, out, fp, identities, shards))
    queue = JobQueue(workspace)
    ids: dict[int, tuple[int, str, int]] = {}  # job -> (evaluation index, model, seed)
    try:
        for i, (cfg, out, _, _, shards) in enumerate(plans):
            for m, s in shards:
                sub = replace(cfg, models=(m,), seeds=(s,), workers=1, out=str(shard_dir(out, m, s)))
                job = queue.submit("grasp_shard", {"eval": sub.to_dict(), "out": str(shard_dir(out, m, s)),
                                                   "device": device},
                                   resources={"num_cpus": 1, "num_gpus": 1 if device.startswith("cuda") else 0})
                ids[job] = (i, m, s)
            log(f"grasping {cfg.scenario}: {len(cfg.models) * len(cfg.seeds) - len(shards)} shard(s) already done, "
                f"{len(shards)} submitted (model x seed)")
        failed = []
        if ids:
            pool = start_pool(executor, workspace=str(workspace), workers=workers, heartbeat_timeout=heartbeat_timeout,
                              ray_address=ray_address, log=log,
                              out_roots=tuple(str(Path(p[1]).resolve()) for p in plans))  # what the shards write

            def done(st) -> None:
                i, m, s = ids[st.id]
                cfg, out, fp, identities, _ = plans[i]
                if st.state.value == "succeeded":
                    n = _merge(cfg, out, shard_dir(out, m, s), identities, fp)
                    merged.append(st.id)
                    log(f"shard {cfg.scenario} / {m} / seed {s}: {n} trial(s) merged ({len(merged) + len(failed)}"
                        f"/{len(ids)})")
                else:
                    failed.append((cfg.scenario, m, s, st.error))
                    log(f"shard {cfg.scenario} / {m} / seed {s} {st.state.value}: {st.error}")

            merged: list[int] = []
            try:
                serve_until_done(queue, pool, ids, kind="grasp_shard", on_done=done, timeout_s=timeout_s,
                                 poll_interval=poll_interval, what="grasp shard(s)")
            finally:
                pool.close()
        if failed:
            raise JobError(f"{len(failed)} grasp shard(s) failed: " + "; ".join(
                f"{sc} / {m} / seed {s}: {e}" for sc, m, s, e in failed))
    finally:
        queue.close()
    # every record is merged now: the runner only aggregates and writes each report
    return [run_evaluation(replace(cfg, workers=1), out_dir=out, show_bar=False, device=device)
            for cfg, out, _, _, _ in plans]

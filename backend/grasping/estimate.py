"""`python -m backend.grasping ... --dry-run`: the shards of an evaluation and the device hours they take.

Measured, not guessed: on this machine (its `--device`), one trial per scenario is prepared (scene, settle, first
view) and every model runs it once. Per (scenario, model, seed) shard:

    seconds = trials x (prepare_s + trial_s[model])

since a shard on the queue (`--executor local|ray`) prepares its own trials. The process pool (`--executor pool`,
the default) prepares each (seed, trial) once for all models, so its total is charged separately:

    pool seconds = sum over scenarios of seeds x trials x (prepare_s + sum over models of trial_s[model])
                   + workers x sum of load_s (each pool process loads every model once)

Model loading is measured apart and charged once per shard.
"""

from __future__ import annotations

import time
from typing import Any

from backend.grasping.config import GraspEvalConfig
from backend.machine import machine_info

__all__ = ["estimate_evaluation", "format_grasp_estimate"]


def estimate_evaluation(configs: list[GraspEvalConfig], *, device: str = "cpu", workers: int = 1) -> dict[str, Any]:
    """Measure one trial per scenario and model and estimate every (scenario, model, seed) shard of `configs`.

    Returns:
        JSON-ready dict: machine, measurement {scenario: {prepare_s, load_s: {model}, trial_s: {model}}}, shards
        [{scenario, model, seed, trials, seconds}], totals (shards, device_hours and wall_hours at `workers` for
        queue shards; pool_device_hours and pool_wall_hours for the process pool; device_s and pool_device_s
        the same device totals in seconds, unrounded to hours).
    """
    from backend.grasping.segmenters import make_segmenter
    from backend.grasping.trial import prepare_trial, run_trial

    measured: dict[str, Any] = {}
    segs: dict[str, Any] = {}
    load_s: dict[str, float] = {}
    for cfg in configs:
        for m in cfg.models:
            if m not in segs:
                t0 = time.perf_counter()
                segs[m] = make_segmenter(m, device=device)
                load_s[m] = round(time.perf_counter() - t0, 3)
        t0 = time.perf_counter()
        prep = prepare_trial(cfg.scenario, cfg.seeds[0], 0, cfg.trial)
        prepare_s = time.perf_counter() - t0
        trial_s = {}
        for m in cfg.models:
            t0 = time.perf_counter()
            run_trial(prep, segs[m], model=m)
            trial_s[m] = round(time.perf_counter() - t0, 3)
        measured[cfg.scenario] = {"prepare_s": round(prepare_s, 3), "trial_s": trial_s}
    shards = []
    for cfg in configs:
        me = measured[cfg.scenario]
        for m in cfg.models:
            for s in cfg.seeds:
                sec = load_s[m] + cfg.trials * (me["prepare_s"] + me["trial_s"][m])
                shards.append({"scenario": cfg.scenario, "model": m, "seed": s, "trials": cfg.trials,
                               "seconds": round(sec, 1)})
    dev_h = sum(x["seconds"] for x in shards) / 3600
    pool_s = sum(len(cfg.seeds) * cfg.trials * (measured[cfg.scenario]["prepare_s"]
                                                + sum(measured[cfg.scenario]["trial_s"][m] for m in cfg.models))
                 for cfg in configs)
    pool_s += max(workers, 1) * sum(load_s.values())
    pool_h = pool_s / 3600
    return {"machine": machine_info(), "device": device,
            "measurement": {"load_s": load_s, "scenarios": measured}, "shards": shards,
            "totals": {"shards": len(shards), "trials": sum(x["trials"] for x in shards),
                       "kind": "GPU" if device.startswith("cuda") else "CPU", "device_hours": round(dev_h, 3),
                       "device_s": round(dev_h * 3600, 1), "pool_device_s": round(pool_s, 1),
                       "workers": workers, "wall_hours": round(dev_h / max(workers, 1), 3),
                       "pool_device_hours": round(pool_h, 3), "pool_wall_hours": round(pool_h / max(workers, 1), 3)}}


def format_grasp_estimate(est: dict[str, Any]) -> str:
    """The estimate as a printable table (one row per scenario and model)."""
    t = est["totals"]
    lines = [f"grasping: {t['shards']} shards (scenario x model x seed), {t['trials']} trials, measured on "
             f"{est['device']} ({est['machine']['host']}, {est['machine'].get('cpu', '?')})", "",
             "| scenario | model | seeds | trials/seed | load s | prepare s/trial | model s/trial | s/shard |",
             "|---|---|---|---|---|---|---|---|"]
    rows: dict[tuple[str, str], list[dict]] = {}
    for x in est["shards"]:
        rows.setdefault((x["scenario"], x["model"]), []).append(x)
    for (sc, m), xs in rows.items():
        me = est["measurement"]["scenarios"][sc]
        lines.append(f"| {sc} | {m} | {len(xs)} | {xs[0]['trials']} | {est['measurement']['load_s'][m]:.1f} | "
                     f"{me['prepare_s']:.1f} | {me['trial_s'][m]:.1f} | {xs[0]['seconds']:.0f} |")
    lines += ["", f"total as queue shards (--executor local|ray): {t['device_hours']:.2f} {t['kind']}-hours; "
              f"{t['wall_hours']:.2f} h wall-clock at {t['workers']} shard(s) at once"]
    if "pool_device_hours" in t:
        lines.append(f"total in the process pool (--executor pool, one preparation per trial for all models): "
                     f"{t['pool_device_hours']:.2f} {t['kind']}-hours; {t['pool_wall_hours']:.2f} h wall-clock at "
                     f"{t['workers']} worker(s)")
    return "\n".join(lines)

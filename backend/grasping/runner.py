"""Run a grasping evaluation: every (seed, trial) once per model, in parallel worker processes, resumably.

Work is split by (seed, trial): a worker prepares the trial once (scene, camera, target, first view: shared by
all models) and runs each model still missing for it. Finished trials are appended as one JSON line each to
`<out>/trials.jsonl` by the parent process (a single `write` on an O_APPEND file), so an interrupted run resumes
where it stopped: records whose (model, seed, trial) and trial-config fingerprint match are skipped. At the end
`grasping.json` and `grasping.md` are (re)written from all records.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from tqdm import tqdm

from backend.grasping.config import GraspEvalConfig, TrialConfig
from backend.grasping.report import GraspReport, aggregate, write_report

__all__ = ["run_evaluation", "load_records", "config_fingerprint", "Progress", "TRIAL_PROTOCOL"]

Progress = Callable[[int, int, str], None]  # (done, total, message)


# The trial protocol's version: bump it when a code change alters what a trial under the same settings records
# (outcomes or fields), so that records made before it are run again instead of mixed in.
# 2: the outline outcomes (grasp offset, finger contacts) and the silhouette fallback for lost depth; records made
#    before them (the reference rows' included, whose identity is their bare name) lack those or ran without it.
TRIAL_PROTOCOL = 2


def config_fingerprint(cfg: TrialConfig) -> str:
    """Short hash of the trial settings and `TRIAL_PROTOCOL`: records made under other settings, or by an older
    protocol, are not reused."""
    doc = {**cfg.to_dict(), "protocol": TRIAL_PROTOCOL}
    return hashlib.blake2b(json.dumps(doc, sort_keys=True).encode(), digest_size=6).hexdigest()


def load_records(path: Path, *, fingerprint: str, scenario: str,
                 identities: dict[str, str] | None = None) -> dict[tuple[str, int, int], dict[str, Any]]:
    """Finished records of trials.jsonl keyed by (model, seed, trial); torn or foreign lines are ignored.

    Args:
        identities: model name -> `model_identity`; a record of a listed model made with other weights (or
            before records carried their identity) is ignored, so it is run again.
    """
    out: dict[tuple[str, int, int], dict[str, Any]] = {}
    if not path.exists():
        return out
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            r = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line torn by a crash mid-write
        if isinstance(r, dict) and r.get("fingerprint") == fingerprint and r.get("scenario") == scenario:
            # A record without model_id predates identities: it stands for its bare name, which is only the
            # identity of the references (oracle, box-only); any model's is rerun.
            if identities is not None and r.get("model") in identities \
                    and r.get("model_id", r["model"]) != identities[r["model"]]:
                continue  # made with other weights under the same name
            out[(r["model"], int(r["seed"]), int(r["trial"]))] = r
    return out


def _end_torn_line(path: Path) -> None:
    """A crash mid-append leaves a line without its newline: end it so the next record starts a fresh line."""
    if path.exists() and path.stat().st_size > 0:
        with open(path, "rb") as fh:
            fh.seek(-1, os.SEEK_END)
            last = fh.read(1)
        if last != b"\n":
            with open(path, "ab") as fh:
                fh.write(b"\n")


def _append_line(path: Path, record: dict[str, Any]) -> None:
    data = (json.dumps(record, allow_nan=False) + "\n").encode()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, data)
        os.fsync(fd)
    finally:
        os.close(fd)


class _Segmenters:
    """The segmenters of one process, built on first use (a model loads once per worker)."""

    def __init__(self, device: str) -> None:
        self.device = device
        self._made: dict[str, Any] = {}

    def get(self, name: str):
        if name not in self._made:
            from backend.grasping.segmenters import make_segmenter

            self._made[name] = make_segmenter(name, device=self.device)
        return self._made[name]


_WORKER: _Segmenters | None = None  # per worker process, set by _init_worker


def _init_worker(device: str) -> None:
    global _WORKER
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch  # in the worker process only: the driver of a references-only run never loads it

    torch.set_num_threads(1)
    _WORKER = _Segmenters(device)


def _run_unit(scenario: str, seed: int, trial: int, models: list[str], cfg_dict: dict[str, Any],
              fingerprint: str, identities: dict[str, str] | None = None,
              segmenters: _Segmenters | None = None) -> list[dict[str, Any]]:
    from backend.grasping.trial import prepare_trial, run_trial

    segs = segmenters or _WORKER
    assert segs is not None, "worker not initialised"
    cfg = TrialConfig.from_dict(cfg_dict)
    t0 = time.perf_counter()
    prep = prepare_trial(scenario, seed, trial, cfg)
    t_prep = time.perf_counter() - t0
    out = []
    for m in models:
        r = run_trial(prep, segs.get(m), model=m).to_dict()
        r["fingerprint"] = fingerprint
        if identities is not None and m in identities:
            r["model_id"] = identities[m]
        r["prepare_s"] = round(t_prep, 4)  # scene build + settle + first render, shared by the models
        out.append(r)
    return out


def _bar(total: int, enabled: bool):
    if not enabled:
        return None
    return tqdm(total=total, unit="trial", desc="grasping", file=sys.stderr, dynamic_ncols=True)


def run_evaluation(cfg: GraspEvalConfig, *, out_dir: str | os.PathLike[str] | None = None,
                   progress: Progress | None = None, show_bar: bool = True, device: str = "cpu",
                   should_stop: Callable[[], bool] | None = None) -> GraspReport:
    """Run (or resume) an evaluation and write its results.

    Args:
        cfg: models, scenario, seeds, trials, workers, trial settings.
        out_dir: results folder (default `cfg.out`); `trials.jsonl`, `grasping.json`, `grasping.md` go there.
        progress: called with (done, total, message) after every finished trial record.
        show_bar: draw a tqdm progress bar on stderr.
        device: torch device of the models.
        should_stop: polled between trials; True stops early (records so far are kept, the report is partial).

    Returns:
        The report over every record of this configuration found in the folder.
    """
    out = Path(out_dir if out_dir is not None else cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    jsonl = out / "trials.jsonl"
    fp = config_fingerprint(cfg.trial)
    _end_torn_line(jsonl)
    from backend.grasping.segmenters import model_identity

    identities = {m: model_identity(m) for m in cfg.models}
    done = load_records(jsonl, fingerprint=fp, scenario=cfg.scenario, identities=identities)
    units = []
    for s in cfg.seeds:
        for t in range(cfg.trials):
            missing = [m for m in cfg.models if (m, s, t) not in done]
            if missing:
                units.append((s, t, missing))
    total = len(cfg.models) * len(cfg.seeds) * cfg.trials
    n_done = total - sum(len(u[2]) for u in units)
    bar = _bar(total, show_bar)
    if bar is not None:
        bar.update(n_done)

    def record(recs: list[dict[str, Any]]) -> None:
        nonlocal n_done
        for r in recs:
            _append_line(jsonl, r)
            done[(r["model"], r["seed"], r["trial"])] = r
            n_done += 1
            msg = f"{r['model']} seed {r['seed']} trial {r['trial']}: {'success' if r['success'] else r['failure']}"
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(msg[:60])
            if progress is not None:
                progress(n_done, total, msg)

    cfg_dict = cfg.trial.to_dict()
    try:
        if cfg.workers == 1 or len(units) <= 1:
            _init_worker(device)
            for s, t, missing in units:
                if should_stop is not None and should_stop():
                    break
                record(_run_unit(cfg.scenario, s, t, missing, cfg_dict, fp, identities))
        else:
            ctx = mp.get_context("spawn")  # fresh interpreters: no forked torch / pybullet state
            with ProcessPoolExecutor(max_workers=cfg.workers, mp_context=ctx, initializer=_init_worker,
                                     initargs=(device,)) as pool:
                futures = [pool.submit(_run_unit, cfg.scenario, s, t, missing, cfg_dict, fp, identities)
                           for s, t, missing in units]
                try:
                    for f in as_completed(futures):
                        record(f.result())
                        if should_stop is not None and should_stop():
                            for other in futures:
                                other.cancel()
                            break
                except BaseException:
                    for other in futures:
                        other.cancel()
                    raise
    finally:
        if bar is not None:
            bar.close()
    records = [done[k] for k in sorted(done, key=lambda k: (cfg.models.index(k[0]) if k[0] in cfg.models else 99,
                                                              k[1], k[2]))
               if k[0] in cfg.models and k[1] in cfg.seeds and k[2] < cfg.trials]
    report = aggregate(records, scenario=cfg.scenario, models=list(cfg.models), seeds=list(cfg.seeds),
                       trials=cfg.trials, config=cfg.to_dict())
    write_report(report, out)
    return report

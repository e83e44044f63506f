"""Run an experiment suite as jobs: submit the missing cells, serve them on local workers or Ray, build the tables.

    run_suite_jobs(suite, out=..., driver=DriverConfig(workspace="sessions", workers=2))
    python -m backend.study --suite study --workers 2   (hands over to python -m backend.jobs.suite_driver)
    python -m backend.study --suite paper ... --executor ray --ray-address auto --device cuda

The driver has each domain's CKA plans computed once, as `experiment_plans` jobs on the workers (cached in
<out>/cka/; skipped when cached), decides which cells are missing (the same
rule as the in-process `run_suite`: a cell JSON made on these base weights with this adapter is kept), and submits
one `experiment_cell` job per missing cell into the workspace's store. A cell already queued or running there (a
previous driver was stopped) is adopted, never submitted twice. Then it serves the queue:

- local: `workers` worker processes (`python -m backend.jobs.worker`, one cell each at a time); a worker that dies
  is replaced, and its cell is re-queued once its heartbeat expired (it resumes from the cell's checkpoint);
- ray: one worker loop in this process with the Ray executor, running up to `workers` cells at once as Ray tasks,
  each reserving `threads` CPUs and, with a CUDA device, one GPU.

Tables are rewritten from the cell JSONs as cells land, so a long suite shows partial tables, and a progress line
(cells done / running / failed, ETA) goes to `log` after every change. The studio's Jobs tab shows the same line.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from backend.config_json import JsonConfig
from backend.errors import ConfigError, JobError
from backend.jobs.pool import serve_until_done

__all__ = ["DriverConfig", "SuiteRunResult", "run_suite_jobs", "submit_cells", "main"]

EXECUTORS = ("local", "ray")


@dataclass(frozen=True)
class DriverConfig(JsonConfig):
    """How the cells are run (runtime only: nothing here changes what a cell computes, apart from the device)."""

    workspace: str = "sessions"  # job store (<workspace>/jobs.sqlite3); the studio's workspace shows the suite
    workers: int = 2  # local: worker processes; ray: cells running at once
    executor: str = "local"  # "local" (worker processes on this machine) or "ray" (tasks on a Ray cluster)
    ray_address: str | None = None  # Ray cluster ("auto", "ray://head:10001"); None: a local Ray (or the one running)
    device: str | None = None  # torch device of every cell (None: cuda where available)
    threads: int | None = 1  # torch CPU threads per cell (= CPUs a Ray task reserves)
    gpus_per_cell: float | None = None  # GPUs a Ray task reserves (None: 1 with a cuda device, else 0)
    heartbeat_timeout: float = 30.0  # a cell whose worker is silent this long (s) is re-queued
    poll_interval: float = 0.5  # seconds between the driver's looks at the store
    max_attempts: int = 3  # runs a cell may take when workers die under it
    keep_runs: bool = False  # keep each cell's run folder (adapter)
    timeout_s: float | None = None  # give up waiting after this long (None: wait for every cell)

    def __post_init__(self) -> None:
        if self.executor not in EXECUTORS:
            raise ConfigError(f"DriverConfig.executor must be one of {list(EXECUTORS)}, got {self.executor!r}")
        if not isinstance(self.workers, int) or self.workers < 1:
            raise ConfigError(f"DriverConfig.workers must be an integer >= 1, got {self.workers!r}")
        if self.ray_address is not None and self.executor != "ray":
            raise ConfigError("DriverConfig.ray_address needs executor='ray' (--executor ray)")
        if self.threads is not None and self.threads < 1:
            raise ConfigError(f"DriverConfig.threads must be >= 1 or None, got {self.threads!r}")
        if self.gpus_per_cell is not None and self.gpus_per_cell < 0:
            raise ConfigError(f"DriverConfig.gpus_per_cell must be >= 0, got {self.gpus_per_cell!r}")
        if not 0.5 <= self.heartbeat_timeout <= 3600:
            raise ConfigError(f"DriverConfig.heartbeat_timeout must be in [0.5, 3600] s, got {self.heartbeat_timeout!r}")
        if self.max_attempts < 1:
            raise ConfigError(f"DriverConfig.max_attempts must be >= 1, got {self.max_attempts!r}")

    def resources(self) -> dict[str, float]:
        """What one cell reserves on Ray: `threads` CPUs, and one GPU per cell on a CUDA device (unless set)."""
        gpus = self.gpus_per_cell
        if gpus is None:
            gpus = 1.0 if (self.device or "").startswith("cuda") else 0.0
        return {"num_cpus": float(self.threads or 1), "num_gpus": float(gpus)}


@dataclass(frozen=True)
class SuiteRunResult:
    """What a driven suite run did."""

    tables: dict[str, Any]  # the tables' JSON (backend.study.tables)
    submitted: list[int]  # job ids this run submitted
    adopted: list[int]  # job ids of cells already queued or running that this run waited for
    skipped: int  # cells already current in <out>/cells/ (not submitted)
    failed: list[dict[str, Any]]  # {"job", "variant", "domain", "seed", "error"} of every cell that did not succeed


def _job_fields(suite, *, out: Path, data_root: Path | None, base_id: str, driver: DriverConfig) -> dict[str, Any]:
    """What every experiment job's config carries (`backend.study.cell_config`): the suite as JSON, its folder, data
    root (absolute), base identity, device and threads."""
    from dataclasses import asdict

    return {"suite": asdict(suite), "out": str(out), "base": base_id, "device": driver.device,
            "threads": driver.threads, "data_root": None if data_root is None else str(Path(data_root).resolve())}


def _cell_job_config(suite, v, d: str, s: int, *, out: Path, data_root: Path | None, base_id: str,
                     driver: DriverConfig) -> dict[str, Any]:
    return {**_job_fields(suite, out=out, data_root=data_root, base_id=base_id, driver=driver),
            "variant": v.label, "domain": d, "seed": s, "keep_runs": driver.keep_runs}


def submit_cells(suite, *, out: Path, data_root: Path | None, driver: DriverConfig, queue,
                 log: Callable[[str], None] = print) -> tuple[list[int], list[int], int]:
    """Submit a job for every missing cell of `suite` (adopting cells already queued or running).

    Returns:
        (submitted job ids, adopted job ids, number of cells already current).
    """
    from backend.study.plans import cell_state
    from backend.study.suite import base_identity, suite_cells

    base_id = base_identity(suite)
    live = {}
    for st in queue.list(states=["queued", "running"], kind="experiment_cell"):
        c = st.config
        live[(c.get("out"), c.get("variant"), c.get("domain"), c.get("seed"), c.get("base"))] = st.id
    submitted, adopted, skipped = [], [], 0
    for v, d, s in suite_cells(suite):
        _, _, done = cell_state(suite, v, d, s, out=out, data_root=data_root, base_id=base_id)
        if done is not None:
            skipped += 1
            continue
        key = (str(out), v.label, d, s, base_id)
        if key in live:
            adopted.append(live[key])
            continue
        cfg = _cell_job_config(suite, v, d, s, out=out, data_root=data_root, base_id=base_id, driver=driver)
        submitted.append(queue.submit("experiment_cell", cfg, resources=driver.resources(),
                                      max_attempts=driver.max_attempts))
    log(f"{suite.name}: {skipped} cell(s) already done, {len(submitted)} submitted, {len(adopted)} already in the "
        f"queue of {Path(driver.workspace).resolve() / 'jobs.sqlite3'}")
    return submitted, adopted, skipped


def submit_plans(suite, *, out: Path, data_root: Path | None, base_id: str, driver: DriverConfig, queue,
                 log: Callable[[str], None] = print) -> list[int]:
    """Submit an `experiment_plans` job for every domain whose CKA plans are not cached for these base weights
    (adopting one already queued or running). Returns the job ids to wait for."""
    from backend.study.plans import cached_plans

    live = {(st.config.get("out"), st.config.get("domain"), st.config.get("base")): st.id
            for st in queue.list(states=["queued", "running"], kind="experiment_plans")}
    ids = []
    for d in suite.domains:
        if cached_plans(out, d, base_id) is not None:
            continue
        key = (str(out), d, base_id)
        if key in live:
            ids.append(live[key])
            continue
        ids.append(queue.submit("experiment_plans", {
            **_job_fields(suite, out=out, data_root=data_root, base_id=base_id, driver=driver), "domain": d},
            resources=driver.resources(), max_attempts=driver.max_attempts))
    if ids:
        log(f"{suite.name}: CKA plans of {len(ids)} domain(s) submitted as jobs")
    return ids


def submit_lr_trials(suite, trials, *, out: Path, data_root: Path | None, base_id: str, driver: DriverConfig,
                     queue, log: Callable[[str], None] = print) -> list[int]:
    """Submit an `experiment_lr` job for every trial (adopting one already queued or running); returns the ids."""
    live = {}
    for st in queue.list(states=["queued", "running"], kind="experiment_lr"):
        c = st.config
        live[(c.get("out"), c.get("method"), c.get("domain"), c.get("lr"), c.get("control_lr"), c.get("seed"),
              c.get("base"))] = st.id
    ids = []
    for t in trials:
        key = (str(out), t.method, t.domain, t.lr, t.control_lr, t.seed, base_id)
        if key in live:
            ids.append(live[key])
            continue
        ids.append(queue.submit("experiment_lr", {
            **_job_fields(suite, out=out, data_root=data_root, base_id=base_id, driver=driver), "method": t.method,
            "domain": t.domain, "lr": t.lr, "control_lr": t.control_lr, "seed": t.seed},
            resources=driver.resources(), max_attempts=driver.max_attempts))
    log(f"{suite.name}: {len(trials)} learning-rate trial(s) as jobs")
    return ids


def _wait_stage(queue, ids: list[int], pool, driver: DriverConfig, log: Callable[[str], None], *, kind: str,
                name: Callable[[dict], str], landed: Callable[[Any], str], what: str) -> list[str]:
    """Serve until every job of a stage before the cells (CKA plans, lr trials) is done; logs `landed(status)` for
    each success and returns "<name> (job id): error" of those that did not succeed."""
    bad: list[str] = []

    def done(st) -> None:
        if st.state.value == "succeeded":
            log(landed(st))
        else:
            bad.append(f"{name(st.config)} (job {st.id}): {st.error or st.state.value}")

    serve_until_done(queue, pool, ids, kind=kind, on_done=done, timeout_s=driver.timeout_s,
                     poll_interval=driver.poll_interval, what=what)
    return bad


def _lr_name(c: dict) -> str:
    return f"{c['method']} / {c['domain']} / lr {c['lr']:g}"


def _wait_lr(queue, ids: list[int], pool, driver: DriverConfig, log: Callable[[str], None]) -> list[str]:
    """Serve until every lr job is done; returns "method / domain / lr (job id): error" of those that failed."""
    return _wait_stage(queue, ids, pool, driver, log, kind="experiment_lr", name=_lr_name, what="lr trial job(s)",
                       landed=lambda st: f"[lr] {_lr_name(st.config)}: val point mIoU "
                                         f"{st.result['val_point_miou']:.3f} (job {st.id})")


def _wait_plans(queue, ids: list[int], pool, driver: DriverConfig, log: Callable[[str], None]) -> list[str]:
    """Serve until every plans job is done; returns "domain (job id): error" of those that did not succeed."""
    return _wait_stage(queue, ids, pool, driver, log, kind="experiment_plans", name=lambda c: c["domain"],
                       what="CKA plans job(s)", landed=lambda st: f"CKA plans of {st.config['domain']} done "
                                                                  f"(job {st.id})")


def run_suite_jobs(suite, *, out: Path, data_root: Path | None = None, driver: DriverConfig | None = None,
                   log: Callable[[str], None] = print, stop_after: str | None = None) -> SuiteRunResult:
    """Run every missing cell of `suite` as an `experiment_cell` job and write the tables as cells land.

    Args:
        suite: the `SuiteConfig`.
        out: suite folder (cells/, cka/, tables); must be visible at the same path on every Ray node.
        data_root: folder with one dataset per domain.
        driver: workspace, executor, workers, device (default: 2 local workers on "sessions").
        log: receives one line per event (submits, landed cells, progress).
        stop_after: "plans" or "lr" (`backend.study.experiments.STAGES`): end after that stage's jobs; no cell is
            submitted and no tables are written (the result's tables are {}).

    Returns:
        A `SuiteRunResult`; its `failed` lists cells that failed (their jobs' logs say why).
    """
    from backend.jobs.client import JobQueue
    from backend.jobs.pool import start_pool
    from backend.study.plans import suite_plans
    from backend.study.suite import base_identity, write_suite_header
    from backend.study.stages import moved_blocks, select_learning_rates
    from backend.study.tables import write_tables

    driver = driver or DriverConfig()
    out = Path(out).resolve()
    base_id = base_identity(suite)
    rows = write_suite_header(suite, out, base_id)
    queue = JobQueue(driver.workspace)
    pool = None

    def workers():
        nonlocal pool
        if pool is None:
            # the workers' roots: the suite's data root (read) and its folder (written), nothing else
            pool = start_pool(driver.executor, workspace=driver.workspace, workers=driver.workers,
                              heartbeat_timeout=driver.heartbeat_timeout, ray_address=driver.ray_address, log=log,
                              data_roots=(str(Path(data_root).resolve()),) if data_root is not None else (),
                              out_roots=(str(out),))
        return pool

    try:
        plan_ids = submit_plans(suite, out=out, data_root=data_root, base_id=base_id, driver=driver, queue=queue,
                                log=log)
        if plan_ids:  # each domain's CKA on a worker (in parallel on a cluster), before any of its cells
            bad = _wait_plans(queue, plan_ids, workers(), driver, log)
            if bad:
                raise JobError("the CKA plans of " + "; ".join(bad) + f" failed; their logs: `python -m backend.jobs "
                               f"log <id> --workspace {driver.workspace}`")
        for d in suite.domains:  # cached now: reads <out>/cka/<domain>.json
            suite_plans(suite, d, out=out, data_root=data_root, base_id=base_id)
        if stop_after == "plans":
            return SuiteRunResult(tables={}, submitted=[], adopted=[], skipped=0, failed=[])
        if suite.lr_grid:  # the lr stage (resumable, one seed): two waves of jobs; every cell reads <out>/lr.json
            log(f"{suite.name}: learning-rate stage on the validation split (resumes from {out / 'lr'})")

            def run_trials(trials) -> None:
                ids = submit_lr_trials(suite, trials, out=out, data_root=data_root, base_id=base_id, driver=driver,
                                       queue=queue, log=log)
                bad = _wait_lr(queue, ids, workers(), driver, log)
                if bad:
                    raise JobError("the lr trials " + "; ".join(bad) + f" failed; their logs: `python -m "
                                   f"backend.jobs log <id> --workspace {driver.workspace}`")

            select_learning_rates(suite, out=out, data_root=data_root, threads=driver.threads, device=driver.device,
                                  log=log, run_trials=run_trials)
        if stop_after == "lr":
            return SuiteRunResult(tables={}, submitted=[], adopted=[], skipped=0, failed=[])
        submitted, adopted, skipped = submit_cells(suite, out=out, data_root=data_root, driver=driver, queue=queue,
                                                   log=log)
        ids = submitted + adopted
        failed: list[dict[str, Any]] = []
        if ids:
            failed = _wait(queue, ids, workers(), driver, log,
                           lambda: write_tables(out, suite=suite, variants=rows, base=base_id))
        if not failed:  # which blocks moved: the kept adapters of the suite's moved rows
            moved_blocks(suite, out=out, data_root=data_root, threads=driver.threads, device=driver.device,
                         base=base_id, log=log)
        tables = write_tables(out, suite=suite, variants=rows, base=base_id)
    finally:
        if pool is not None:
            pool.close()
        queue.close()
    return SuiteRunResult(tables=tables, submitted=submitted, adopted=adopted, skipped=skipped, failed=failed)


def _wait(queue, ids: list[int], pool, driver: DriverConfig, log: Callable[[str], None],
          rewrite_tables: Callable[[], Any]) -> list[dict[str, Any]]:
    """Serve until every job in `ids` is done; rewrite the tables whenever a cell lands. Returns the failures."""
    from backend.study.suite_progress import format_progress, suite_progress

    failed: list[dict[str, Any]] = []
    landed = []
    last_line = [""]

    def done(st) -> None:
        c = st.config
        if st.state.value == "succeeded":
            landed.append(st.id)
            log(f"cell {c['variant']} / {c['domain']} / seed {c['seed']}: point mIoU "
                f"{st.result['point_miou']:.3f} (job {st.id}, attempt {st.attempts})")
        else:
            failed.append({"job": st.id, "variant": c["variant"], "domain": c["domain"], "seed": c["seed"],
                           "error": st.error or st.state.value})
            log(f"cell {c['variant']} / {c['domain']} / seed {c['seed']} {st.state.value}: {st.error} "
                f"(`python -m backend.jobs log {st.id} --workspace {driver.workspace}`)")

    def round_(statuses: list) -> None:
        if landed:
            rewrite_tables()
            landed.clear()
        progress = suite_progress(statuses, parallel=driver.workers)
        line = format_progress(progress[0]) if progress else ""
        if line and line.split(", ETA")[0] != last_line[0].split(", ETA")[0]:
            log(line)
        last_line[0] = line

    serve_until_done(queue, pool, ids, kind="experiment_cell", on_done=done, timeout_s=driver.timeout_s,
                     poll_interval=driver.poll_interval, what="cell(s)", on_round=round_)
    return failed


def main(argv: list[str] | None = None) -> int:
    """CLI (the arguments of `python -m backend.study`): run the suite's cells as jobs."""
    import sys

    from backend.errors import DatasetError
    from backend.study.experiments import build_parser, stop_message, suite_from_args

    a = build_parser().parse_args(argv)
    try:
        suite = suite_from_args(a)
        out = a.out or Path("bench/results/experiments") / suite.name
        driver = DriverConfig(workspace=a.workspace, workers=max(a.workers, 1 if a.executor == "local" else 2),
                              executor=a.executor, ray_address=a.ray_address, device=a.device,
                              threads=a.threads or 1, heartbeat_timeout=a.heartbeat_timeout, keep_runs=a.keep_runs)
        res = run_suite_jobs(suite, out=out, data_root=a.data_root, driver=driver, log=lambda s: print(s, flush=True),
                             stop_after=a.stop_after)
    except (ConfigError, DatasetError, JobError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if a.stop_after:
        print(stop_message(a.stop_after, out))
        return 0
    print((Path(out) / "tables.md").read_text())
    if res.failed:
        print(f"{len(res.failed)} cell(s) failed: " + "; ".join(
            f"{f['variant']} / {f['domain']} / s{f['seed']} (job {f['job']}): {f['error']}" for f in res.failed),
            file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

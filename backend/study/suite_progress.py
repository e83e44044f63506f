"""Progress of experiment suites run as `experiment_cell` jobs: cells done / running / queued / failed and an ETA.

Pure and light (no torch, no store access): it takes the queue's `JobStatus` list, so the CLI driver and the
studio's Jobs tab (through `backend.api.suite_progress`) compute the same numbers from the same store.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Iterable

__all__ = ["SuiteProgress", "suite_progress", "format_progress"]

CELL_KIND = "experiment_cell"


@dataclass(frozen=True)
class SuiteProgress:
    """Where one suite folder's cells stand in the queue (the latest job per cell counts)."""

    suite: str  # the suite's name
    out: str  # the suite folder (cells/ and tables land there)
    total: int  # cells submitted as jobs for this folder
    done: int  # succeeded
    running: int
    queued: int
    failed: int  # failed or cancelled
    retried: int  # cells whose job needed more than one attempt (a worker died under it)
    cell_seconds: float | None  # mean wall time of a finished cell's attempt (s), None before the first
    eta_s: float | None  # remaining cells x mean cell time / cells running at once; None when unknown

    @property
    def finished(self) -> bool:
        """True when no cell is queued or running."""
        return self.running == 0 and self.queued == 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return asdict(self)


def suite_progress(statuses: Iterable[Any], *, parallel: int | None = None) -> list[SuiteProgress]:
    """Group `experiment_cell` job statuses by suite folder and count them.

    Args:
        statuses: `backend.jobs.JobStatus` objects (other kinds are ignored).
        parallel: cells that run at once (for the ETA); None = the number running now (at least 1).

    Returns:
        One `SuiteProgress` per suite folder, most recently submitted first.
    """
    latest: dict[str, dict[tuple, Any]] = {}
    names: dict[str, str] = {}
    newest: dict[str, float] = {}
    for st in statuses:
        if st.kind != CELL_KIND:
            continue
        cfg = st.config
        out = str(cfg.get("out", ""))
        key = (cfg.get("variant"), cfg.get("domain"), cfg.get("seed"))
        cells = latest.setdefault(out, {})
        if key not in cells or cells[key].id < st.id:
            cells[key] = st
        names[out] = str(cfg.get("suite", {}).get("name", "?"))
        newest[out] = max(newest.get(out, 0.0), st.created)
    res = []
    for out, cells in latest.items():
        states = [c.state.value for c in cells.values()]
        took = [c.finished - c.started for c in cells.values()
                if c.state.value == "succeeded" and c.started and c.finished and (c.result or {}).get("ran", True)]
        mean = sum(took) / len(took) if took else None
        running, queued = states.count("running"), states.count("queued")
        par = parallel or max(running, 1)
        eta = None if mean is None else (queued + running) * mean / max(par, 1)
        if mean is not None and running == 0 and queued == 0:
            eta = 0.0
        res.append(SuiteProgress(suite=names[out], out=out, total=len(cells), done=states.count("succeeded"),
                                 running=running, queued=queued,
                                 failed=states.count("failed") + states.count("cancelled"),
                                 retried=sum(1 for c in cells.values() if c.attempts > 1),
                                 cell_seconds=None if mean is None else round(mean, 2),
                                 eta_s=None if eta is None else round(eta, 1)))
    return sorted(res, key=lambda p: -newest[p.out])


def format_progress(p: SuiteProgress) -> str:
    """One line for the CLI and the Jobs tab, e.g. "study: 12/305 done, 2 running, 291 queued, 0 failed, ETA 3.1 h"."""
    if p.eta_s is None:
        eta = "ETA after the first cell"
    elif p.eta_s < 120:
        eta = f"ETA {p.eta_s:.0f} s"
    elif p.eta_s < 7200:
        eta = f"ETA {p.eta_s / 60:.0f} min"
    else:
        eta = f"ETA {p.eta_s / 3600:.1f} h"
    retried = f", {p.retried} retried" if p.retried else ""
    return (f"{p.suite}: {p.done}/{p.total} cells done, {p.running} running, {p.queued} queued, {p.failed} failed"
            f"{retried}, {eta}")

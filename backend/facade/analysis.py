"""The analysis half of the `Engine` facade: CKA reports and rank plans, paired "which blocks moved" jobs, and
dataset-level evaluations with their failure breakdowns (a mixin of `backend.api.Engine`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from backend.analysis.allocation import RankPlan
from backend.errors import MissingReportError

__all__ = ["SavedReport", "AnalysisMixin"]

_REPO = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class SavedReport:
    """A layer-similarity report and the file it was read from; attributes of the report read through."""

    path: Path
    report: Any

    def __getattr__(self, name: str) -> Any:
        return getattr(self.report, name)


class AnalysisMixin:
    """CKA reports, rank plans and the analysis jobs of an `Engine`."""

    def cka_reports(self) -> list[SavedReport]:
        """Saved layer-similarity reports: the workspace's (newest first), then those shipped in bench/results/cka."""
        from backend.analysis.report import LayerSimilarityReport

        dirs = [self.config.workspace / "analysis"]
        if self.config.shipped_reports:
            dirs.append(_REPO / "bench" / "results" / "cka")
        out = []
        for d in dirs:
            files = sorted(d.glob("*.json"), key=lambda p: p.stat().st_mtime, reverse=True) if d.exists() else []
            for f in files:
                try:
                    r = LayerSimilarityReport.load(f)
                except Exception:  # noqa: BLE001 - a stray JSON that is not a report is not an error here
                    continue
                out.append(SavedReport(path=f, report=r))
        return out

    def plan_ranks(self, report: Any, strategy: str = "regimes", **options: Any) -> RankPlan:
        """The LoRA rank plan implied by a report (`backend.analysis.allocation.plan_ranks`)."""
        from backend.analysis.allocation import plan_ranks

        if isinstance(report, SavedReport):
            report = report.report
        return plan_ranks(report, strategy, **options)

    def rank_plan(self, model: str, strategy: str = "regimes", **options: Any) -> RankPlan:
        """RepSAM's ranks for fine-tuning `model`, from the newest CKA report measured on that model's base.

        Raises:
            MissingReportError: no report of this model exists (never another model's: ranks measured on other
                weights would mean nothing here). Run a CKA analysis of this model first.
        """
        entries = {e.name: e for e in self.list_models()}
        base = entries[model].base if model in entries else model
        reports = [r for r in self.cka_reports() if r.model == base]
        if not reports:
            have = sorted({str(r.model) for r in self.cka_reports()})
            raise MissingReportError(
                f"RepSAM plans its ranks from a CKA report of {base}, and there is none yet"
                + (f" (reports exist for {', '.join(have)} only)" if have else "")
                + ": compute one (CKA tab, 'Compute new (job)'), or choose method 'lora'")
        return self.plan_ranks(reports[0], strategy, **options)

    def analyze_layers(self, model: str, source: str | Path, target: str | Path, **options: Any):
        """Run the analysis in this process (scripts); the studio submits a `cka` job instead."""
        from backend.analysis.layer_shift import analyze_layers

        entries = {e.name: e for e in self.list_models()}
        handle, lock = self._base(entries[model].base if model in entries else model)
        with lock:
            return analyze_layers(handle, self.resolve_data_path(source), self.resolve_data_path(target), **options)


    def submit_paired_cka(self, model: str, *, images: str | Path | None = None, n_images: int = 16,
                          seeds: int = 3, priority: int = 0) -> int:
        """Queue "which blocks moved": paired CKA between a fine-tuned model (a name from `list_models` with a
        run folder) and its frozen base, on `images` (default: the run's own training dataset)."""
        from backend.errors import ConfigError
        from backend.training.run import read_config

        entries = {e.name: e for e in self.list_models()}
        entry = entries.get(model)
        if entry is None or entry.run_dir is None:
            runs = sorted(n for n, e in entries.items() if e.run_dir is not None)
            raise ConfigError(f"{model!r} is not a fine-tuned model; compare one of {runs or 'none yet'} with its base")
        source = images if images is not None else read_config(entry.run_dir).dataset
        return self.submit_job("cka", {"measure": "paired", "model": entry.base, "other": str(entry.run_dir.resolve()),
                                       "source": str(source), "target": str(source), "n_images": n_images,
                                       "seeds": seeds, "name": f"paired__{Path(str(entry.run_dir)).name}"},
                               priority=priority)

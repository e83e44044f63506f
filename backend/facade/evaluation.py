"""The failure-browser half of the `Engine` facade: dataset-level evaluations as jobs, their records and
breakdowns, fixed / broken between two models, and the worst frames sent to an annotation session
(a mixin of `backend.api.Engine`)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from backend.errors import ConfigError
from backend.evaluation.breakdown import fixed_broken
from backend.evaluation.config import EvaluationConfig
from backend.evaluation.records import read_records
from backend.sessions import AnnotationSession

__all__ = ["EvaluationInfo", "EvaluationMixin"]


@dataclass(frozen=True)
class EvaluationInfo:
    """One evaluation in the workspace: its folder name, config and whether every frame is done."""

    name: str
    path: Path
    models: tuple[str, ...]
    dataset: str
    split: str | None
    prompt: str
    complete: bool
    n_records: int


def _read_config(folder: Path) -> EvaluationConfig | None:
    """An evaluation folder's config.json, validated; None when it is missing or damaged in any way."""
    try:
        return EvaluationConfig.from_dict(json.loads((folder / "config.json").read_bytes().decode("utf-8")))
    except (OSError, ValueError, TypeError):  # ConfigError is a ValueError; so are JSON and UTF-8 errors
        return None


class EvaluationMixin:
    """Evaluations of an `Engine` (workspace folder <workspace>/evaluations/<name>/)."""

    @property
    def evaluations_dir(self) -> Path:
        return self.config.workspace / "evaluations"

    def submit_evaluation(self, models: list[str], dataset: str | Path, *, split: str | None = "test",
                          prompt: str = "both", max_frames: int | None = None, name: str = "",
                          min_area_px: int = 64, priority: int = 0, max_clicks: int = 20) -> int:
        """Queue an `evaluate` job of `models` (names from `list_models`) on a dataset under the data root
        (`prompt="clicks"`: the click protocol with at most `max_clicks` clicks per object)."""
        entries = {e.name: e for e in self.list_models()}
        unknown = [m for m in models if m not in entries]
        if unknown:
            raise ConfigError(f"unknown model(s) {unknown}; choose among {sorted(entries)}")
        specs = [str(entries[m].run_dir.resolve()) if entries[m].run_dir is not None else entries[m].base
                 for m in models]
        return self.submit_job("evaluate", {"models": specs, "labels": list(models), "dataset": str(dataset),
                                            "split": split, "prompt": prompt, "max_frames": max_frames,
                                            "name": name, "min_area_px": min_area_px, "max_clicks": max_clicks},
                               priority=priority)

    def evaluations(self) -> list[EvaluationInfo]:
        """The workspace's evaluations, newest first.

        A folder whose config.json is missing or damaged is left out (one bad evaluation never hides the others);
        bad lines of an instances.jsonl are skipped (`backend.evaluation.records.scan_records` names them)."""
        out = []
        root = self.evaluations_dir
        dirs = sorted((d for d in root.iterdir() if d.is_dir()), key=lambda d: d.stat().st_mtime,
                      reverse=True) if root.exists() else []
        for d in dirs:
            cfg = _read_config(d)
            if cfg is None:
                continue
            summary = self._summary(d)
            out.append(EvaluationInfo(d.name, d, cfg.labels, cfg.dataset, cfg.split, cfg.prompt,
                                      bool(summary.get("complete")),
                                      sum(1 for r in read_records(d / "instances.jsonl") if not r.get("empty"))))
        return out

    def _evaluation_dir(self, name: str) -> Path:
        path = self.resolve_workspace_path(self.evaluations_dir / name)
        if not (path / "config.json").is_file():
            known = ", ".join(e.name for e in self.evaluations()) or "none yet"
            raise ConfigError(f"no evaluation {name!r} in {self.evaluations_dir} (evaluations: {known})")
        return path

    @staticmethod
    def _summary(path: Path) -> dict[str, Any]:
        try:
            summary = json.loads((path / "summary.json").read_bytes().decode("utf-8"))
        except (OSError, ValueError):
            return {}
        return summary if isinstance(summary, dict) else {}

    def evaluation_summary(self, name: str) -> dict[str, Any]:
        """summary.json of an evaluation (per-model means and breakdowns by attribute), {} while it runs."""
        return self._summary(self._evaluation_dir(name))

    def evaluation_records(self, name: str, *, model: str | None = None, prompt: str | None = None,
                           where: dict[str, Any] | None = None, worst_first: bool = True) -> list[dict[str, Any]]:
        """The instance records of an evaluation, filtered (model, prompt, attribute == value or bin label)."""
        from backend.evaluation.breakdown import bin_of

        recs = [r for r in read_records(self._evaluation_dir(name) / "instances.jsonl") if not r.get("empty")]
        if model is not None:
            recs = [r for r in recs if r["model"] == model]
        if prompt is not None:
            recs = [r for r in recs if r["prompt"] == prompt]
        for attr, want in (where or {}).items():
            recs = [r for r in recs if str(r.get(attr)) == str(want) or bin_of(attr, r.get(attr)) == want]
        return sorted(recs, key=lambda r: r["iou"]) if worst_first else recs

    def evaluation_dataset(self, name: str) -> tuple[str, str | None]:
        """(dataset path, split) an evaluation ran on, to open its frames."""
        cfg = _read_config(self._evaluation_dir(name))
        if cfg is None:
            raise ConfigError(f"the config.json of evaluation {name!r} is damaged; delete {self.evaluations_dir / name} "
                              "and run the evaluation again")
        return cfg.dataset, cfg.split

    def fixed_broken(self, name: str, model_a: str, model_b: str, *, prompt: str = "point",
                     threshold: float = 0.5) -> dict[str, Any]:
        """How `model_b` changes `model_a`'s IoU on the same instances (`backend.evaluation.breakdown`)."""
        return fixed_broken(self.evaluation_records(name, worst_first=False), model_a, model_b, prompt=prompt,
                            threshold=threshold)

    def replay_clicks(self, frame: Any, clicks: list[list[float]], *, model: str) -> list[Any]:
        """Replay a click record's clicks ([x, y, label] each, frame pixels) on `frame` as the studio does: click 1
        alone (SAM's best of three), then each later click added to the previous ones with the previous mask's
        low-res logits as `mask_input` — the click protocol's own path, so mask k has the record's IoU after k
        clicks. Returns one `MaskPrediction` (K = 1) per click."""
        import numpy as np

        from backend.models.prompt import Prompt

        if not clicks:
            raise ConfigError("replay_clicks: the record has no clicks (is it a `--prompt clicks` evaluation?)")
        out, logits = [], None
        for k in range(1, len(clicks) + 1):
            pts = np.array([c[:2] for c in clicks[:k]], np.float64)
            prompt = Prompt(points=pts, labels=np.array([int(c[2]) for c in clicks[:k]], np.int64))
            p = self.segment(frame, prompt, models=[model],
                             mask_inputs=None if logits is None else {model: logits})[model]
            logits = p.low_res_logits[p.best]
            out.append(p)
        return out

    def failures_to_session(self, name: str, model: str, *, n: int = 10, session: str = "",
                            prompt: str | None = None) -> AnnotationSession:
        """Put the `n` frames holding `model`'s worst instances on an annotation session's to-annotate list.

        The session (default `failures-<evaluation>`) lists each frame once, worst first, with why it is there;
        the Session tab steps through them and a fine-tune job trains on what gets annotated."""
        if n < 1:
            raise ConfigError(f"n must be >= 1, got {n}")
        dataset, _ = self.evaluation_dataset(name)
        root = self.config.data_root.resolve()
        rel = str(Path(dataset).resolve().relative_to(root)) if Path(dataset).resolve().is_relative_to(root) \
            else dataset
        s = AnnotationSession.open_or_create(self.config.workspace / "annotations", session or f"failures-{name}")
        seen: set[str] = set()
        for r in self.evaluation_records(name, model=model, prompt=prompt):
            if r["frame_id"] in seen:
                continue
            seen.add(r["frame_id"])
            s.add_todo(dataset=rel, frame_id=r["frame_id"],
                       note=f"{model} IoU {r['iou']:.2f} on instance {r['instance_id']} ({r['prompt']} prompt)")
            if len(seen) >= n:
                break
        s.save()
        return s

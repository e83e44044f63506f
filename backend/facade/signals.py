"""The label-free half of the Failures tab: rank an UNLABELLED dataset or recording by a validated failure signal
(a mixin of `backend.api.Engine`).

`rank_unlabelled` scores every mask of "segment everything" on frames spread over the dataset (or every accepted
mask of an annotation session, re-decoded from its prompt) with the label-free signals
(`backend.evaluation.signal_run`) and orders them least confident first ("probably wrong, annotate first") by the
ranking `bench/bench_signals.py` validated (`backend.evaluation.failure_ranking`). The ranking is saved in
<workspace>/rankings/<name>.json; `ranking_to_session` puts the frames of its least confident masks on an annotation
session's to-annotate list, as `failures_to_session` does for a labelled evaluation.
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path
from typing import Any

import numpy as np

from backend.atomic import atomic_write_json
from backend.errors import ConfigError
from backend.sessions import AnnotationSession

__all__ = ["SignalsMixin", "STUDIO_EVERYTHING"]

# the studio's "segment everything" settings (docs/effort.md): a 16 x 16 grid, filters at 0.7 / 0.85
STUDIO_EVERYTHING = {"points_per_side": 16, "pred_iou_thresh": 0.7, "stability_score_thresh": 0.85}
SOURCES = ("everything", "session")


def _clean(v: Any) -> Any:
    return None if isinstance(v, float) and not np.isfinite(v) else (round(v, 6) if isinstance(v, float) else v)


class SignalsMixin:
    """Label-free failure rankings of an `Engine` (workspace folder <workspace>/rankings/)."""

    @property
    def rankings_dir(self) -> Path:
        return self.config.workspace / "rankings"

    def ranking_choices(self) -> tuple[str, ...]:
        """The rankings on offer, the validated default first ("combined" only when it won its validation)."""
        from backend.evaluation.failure_ranking import ranking_choices

        return ranking_choices()

    def rank_unlabelled(self, dataset: str | Path, *, model: str, source: str = "everything", session: str = "",
                        ranking: str | None = None, max_frames: int = 8, name: str = "",
                        everything: dict[str, Any] | None = None) -> dict[str, Any]:
        """Rank the masks of an unlabelled dataset or recording by a label-free signal, least confident first.

        Args:
            dataset: a dataset or recording under the data root (its frames need no masks).
            model: a name from `list_models`.
            source: "everything" (every mask "segment everything" finds on `max_frames` frames spread evenly over
                the dataset) or "session" (every mask accepted into annotation session `session` from this
                dataset, re-decoded from its prompt).
            ranking: a name from `ranking_choices` (None = the validated default).
            everything: `EverythingConfig` fields (default: the studio's 16 x 16 grid, filters 0.7 / 0.85).
        Returns:
            {"name", "dataset", "model", "source", "ranking", "frames": [indices scored], "rows": [{"frame_index",
            "frame_id", "point" [x, y], "area", "confidence", <signals>} least confident first]}; also saved.
        """
        if source not in SOURCES:
            raise ConfigError(f"source must be one of {SOURCES}, got {source!r}")
        if max_frames < 1:
            raise ConfigError(f"max_frames must be >= 1, got {max_frames}")
        ranking = ranking or self.ranking_choices()[0]
        if ranking not in self.ranking_choices():
            raise ConfigError(f"unknown ranking {ranking!r}; choose among {', '.join(self.ranking_choices())}")
        if model not in {e.name for e in self.list_models()}:
            raise ConfigError(f"unknown model {model!r}; choose among {sorted(e.name for e in self.list_models())}")
        ds = self.open_dataset(dataset)
        if len(ds) == 0:
            raise ConfigError(f"{dataset} has no frames to rank")
        rel = self._data_relative(dataset)
        rows = self._session_rows(ds, (rel, str(dataset)), model, session) if source == "session" else \
            self._everything_rows(ds, model, max_frames, {**STUDIO_EVERYTHING, **(everything or {})})
        safe = re.sub(r"[^A-Za-z0-9_.-]+", "-", name or f"{Path(rel).stem}-{model}-{source}").strip("-.") or "ranking"
        out = {"name": safe, "dataset": rel, "model": model, "source": source, "session": session,
               "ranking": ranking, "created": time.time(), "frames": sorted({r["frame_index"] for r in rows}),
               "rows": [{k: _clean(v) for k, v in r.items()} for r in rows]}
        return self._order(out, ranking)

    def rerank(self, name: str, ranking: str) -> dict[str, Any]:
        """A saved ranking ordered by another signal (no model runs: the signals are saved with it)."""
        if ranking not in self.ranking_choices():
            raise ConfigError(f"unknown ranking {ranking!r}; choose among {', '.join(self.ranking_choices())}")
        return self._order(self.ranking(name), ranking)

    def _order(self, out: dict[str, Any], ranking: str) -> dict[str, Any]:
        """`out`'s rows scored by `ranking` and sorted least confident first (a missing score ranks in the middle);
        saved as <workspace>/rankings/<name>.json."""
        from backend.evaluation.failure_ranking import rank_confidence

        rows = out["rows"]
        conf = rank_confidence(rows, ranking) if rows else np.zeros(0)
        mid = float(np.nanmedian(conf)) if np.isfinite(conf).any() else 0.0
        order = sorted(range(len(rows)), key=lambda i: (np.nan_to_num(conf[i], nan=mid), i))
        out = {**out, "ranking": ranking,
               "rows": [{**rows[i], "confidence": _clean(float(conf[i]))} for i in order]}
        atomic_write_json(self.rankings_dir / f"{out['name']}.json", out, allow_nan=False)
        return out

    def _data_relative(self, dataset: str | Path) -> str:
        p = self.resolve_data_path(dataset)
        root = self.config.data_root.resolve()
        return str(p.relative_to(root)) if p.is_relative_to(root) else str(p)

    def _everything_rows(self, ds: Any, model: str, max_frames: int, cfg: dict[str, Any]) -> list[dict[str, Any]]:
        from backend.evaluation.signal_run import everything_signals
        from backend.models.everything import EverythingConfig, segment_everything

        config = EverythingConfig.from_dict(cfg)
        indices = sorted({int(i) for i in np.linspace(0, len(ds) - 1, min(max_frames, len(ds)))})
        rows = []
        self._tune_threads()
        pred, lock = self._predictor(model)
        for index in indices:
            frame = ds[index]
            with lock:
                pred.set_image(frame)
                masks = segment_everything(pred, config)
                sig = everything_signals(pred, frame, masks, seed=index)
            for j, (m, s) in enumerate(zip(masks, sig)):
                rows.append({"frame_index": index, "frame_id": str(ds.ids[index]), "mask": j,
                             "point": [round(float(v), 2) for v in m["point_coords"][0]], "area": m["area"],
                             "bbox": m["bbox"], **s})
        return rows

    def _session_rows(self, ds: Any, names: tuple[str, str], model: str, session: str) -> list[dict[str, Any]]:
        from backend.evaluation.signal_run import prediction_signals
        from backend.models.prompt import Prompt

        if not session:
            raise ConfigError("ranking a session's prompts needs the session's name")
        s = AnnotationSession.load(self.config.workspace / "annotations", session)
        anns = [a for a in s.annotations if a.dataset in names and a.prompt]
        if not anns:
            raise ConfigError(f"session {session!r} has no prompted masks on {names[0]}: accept some masks from the "
                              "Compare tab first, or rank with 'segment everything'")
        rows = []
        pred, lock = self._predictor(model)
        for a in anns:
            pts = np.asarray(a.prompt.get("points") or np.zeros((0, 2)), np.float64).reshape(-1, 2)
            labels = np.asarray(a.prompt.get("labels") or np.zeros(0), np.int64)
            box = a.prompt.get("box")
            prompt = Prompt(points=pts, labels=labels, box=None if box is None else np.asarray(box, np.float64))
            frame = ds[a.frame_index]
            single = len(pts) == 1 and box is None
            with lock:
                pred.set_image(frame)
                p = pred.predict(prompt, multimask=single)
                sig = prediction_signals(pred, frame, prompt, p, p.best, seed=a.id)
            point = pts[int(np.flatnonzero(labels == 1)[0])] if (labels == 1).any() else \
                np.asarray(frame.rgb.shape[1::-1], np.float64) / 2
            rows.append({"frame_index": a.frame_index, "frame_id": a.frame_id, "annotation": a.id,
                         "point": [round(float(v), 2) for v in point], "area": int(p.masks[p.best].sum()), **sig})
        return rows

    def rankings(self) -> list[str]:
        """Names of the saved label-free rankings, newest first."""
        d = self.rankings_dir
        files = sorted(d.glob("*.json"), key=lambda p: p.stat().st_mtime, reverse=True) if d.exists() else []
        return [p.stem for p in files]

    def ranking(self, name: str) -> dict[str, Any]:
        """A saved ranking (what `rank_unlabelled` returned)."""
        path = self.resolve_workspace_path(self.rankings_dir / f"{name}.json")
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError):
            known = ", ".join(self.rankings()) or "none yet"
            raise ConfigError(f"no readable ranking {name!r} in {self.rankings_dir} (rankings: {known}); rank the "
                              "dataset again") from None

    def ranking_to_session(self, name: str, *, n: int = 10, session: str = "") -> AnnotationSession:
        """Put the frames of a ranking's `n` least confident masks on an annotation session's to-annotate list
        (default session `unlabelled-<ranking>`), each frame once, least confident first, with why it is there."""
        if n < 1:
            raise ConfigError(f"n must be >= 1, got {n}")
        r = self.ranking(name)
        s = AnnotationSession.open_or_create(self.config.workspace / "annotations", session or f"unlabelled-{name}")
        seen: set[str] = set()
        for row in r["rows"]:
            if row["frame_id"] in seen:
                continue
            seen.add(row["frame_id"])
            conf = "n/a" if row.get("confidence") is None else f"{row['confidence']:.2f}"
            s.add_todo(dataset=r["dataset"], frame_id=row["frame_id"],
                       note=f"probably wrong: {r['model']} {r['ranking']} confidence {conf} at "
                            f"({row['point'][0]:.0f}, {row['point'][1]:.0f}), no ground truth")
            if len(seen) >= n:
                break
        s.save()
        return s

"""The narrow facade the studio and scripts use to reach the engine.

Two levels:
- module functions for stateless work (`open_dataset`, `frame`, `point_cloud`, ...);
- `Engine`, one object per studio process holding what is shared on purpose (the configured roots, the loaded
  models with their embedding cache, the job queue). The UI talks to the engine only through it.

Every user-typed path goes through `Engine.resolve_data_path` / `resolve_workspace_path` and so stays inside the
configured data and workspace roots.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from backend.data import RGBDDataset, RGBDFrame, detect_format
from backend.data import open_dataset as _open_dataset
from backend.data.pointcloud import point_cloud as _point_cloud
from backend.errors import DatasetError, ModelError, RepSAMError
from backend.models.catalog import ModelEntry, model_catalog
from backend.models.prompt import Prompt
from backend.paths import resolve_inside
from backend.sessions import AnnotationSession, list_sessions

_REPO = Path(__file__).resolve().parent.parent

__all__ = [
    "EngineConfig",
    "ModelEntry",
    "SavedReport",
    "Engine",
    "DatasetInfo",
    "open_dataset",
    "frame",
    "point_cloud",
    "RepSAMError",
    "Prompt",
    "AnnotationSession",
    "list_sessions",
]


def open_dataset(root: str | Path, fmt: str | None = None, *, split: str | None = None, camera: str | None = None,
                 strict: bool = False) -> RGBDDataset:
    """Open a dataset in any supported layout (see `backend.data.open_dataset`)."""
    return _open_dataset(root, fmt, split=split, camera=camera, strict=strict)


def frame(dataset: RGBDDataset, index: int) -> RGBDFrame:
    """Frame `index` of `dataset` (`CorruptFrameError` naming the file when it cannot be read)."""
    return dataset[index]


def point_cloud(frame: RGBDFrame, *, stride: int = 1, max_points: int | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Valid-depth pixels as points float32[N,3] (metres, OpenCV camera frame), colours uint8[N,3], pixels
    int32[N,2] (x, y)."""
    return _point_cloud(frame, stride=stride, max_points=max_points)


@dataclass(frozen=True)
class DatasetInfo:
    """A dataset found under the data root.

    Args:
        name: path relative to the data root (what the UI shows and passes back).
        path: absolute path.
        fmt: detected format name.
        frames: number of frames (all splits).
    """

    name: str
    path: Path
    fmt: str
    frames: int


@dataclass(frozen=True)
class SavedReport:
    """A layer-similarity report and the file it was read from; attributes of the report read through."""

    path: Path
    report: Any

    def __getattr__(self, name: str) -> Any:
        return getattr(self.report, name)


@dataclass
class EngineConfig:
    """What a studio (or script) process runs on.

    Args:
        data_root: datasets are looked for and opened only under this folder.
        workspace: jobs database, runs, annotation sessions and caches live here.
        models: model names or checkpoint paths offered for comparison (besides shipped adapters and runs).
        device: torch device for interactive inference.
        cache_size: image embeddings kept in memory per model.
        extra_roots: further folders paths may point into (e.g. where real SAM checkpoints live).
        shipped_reports: also offer the CKA reports shipped in bench/results/cka (besides the workspace's).
    """

    data_root: Path = Path("datasets")
    workspace: Path = Path("sessions")
    models: tuple[str, ...] = ("sam-tiny",)
    device: str = "cpu"
    cache_size: int = 32
    extra_roots: tuple[Path, ...] = field(default_factory=tuple)
    shipped_reports: bool = True

    def __post_init__(self) -> None:
        self.data_root = Path(self.data_root)
        self.workspace = Path(self.workspace)
        self.models = tuple(self.models)
        self.extra_roots = tuple(Path(p) for p in self.extra_roots)
        if self.cache_size < 1:
            raise ValueError(f"EngineConfig.cache_size must be >= 1, got {self.cache_size}")
        if not self.models:
            raise ValueError("EngineConfig.models must name at least one model")


class Engine:
    """The engine as one studio process sees it (shared state, shared on purpose).

    Thread-safe: the studio calls it from viser's callback threads.
    """

    def __init__(self, config: EngineConfig) -> None:
        self.config = config
        self.config.workspace.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        self._datasets: dict[tuple[str, str | None], RGBDDataset] = {}
        self._worker = None
        self._queue = None
        self._bases: dict[str, Any] = {}
        self._base_locks: dict[str, threading.Lock] = {}
        self._predictors: dict[str, Any] = {}
        self._cache = None

    # -- paths --------------------------------------------------------------------------------------------
    def resolve_data_path(self, path: str | Path) -> Path:
        """A user-typed dataset path, confined to the data root (and extra roots)."""
        return resolve_inside(path, [self.config.data_root, *self.config.extra_roots], what="dataset path")

    def resolve_workspace_path(self, path: str | Path) -> Path:
        """A user-typed output/session path, confined to the workspace."""
        return resolve_inside(path, [self.config.workspace], what="workspace path")

    # -- data ---------------------------------------------------------------------------------------------
    def list_datasets(self, *, max_depth: int = 3) -> list[DatasetInfo]:
        """Datasets found under the data root (a folder is reported once, at the top of its layout)."""
        root = self.config.data_root.resolve()
        found: list[DatasetInfo] = []
        if not root.exists():
            return found

        def walk(d: Path, depth: int) -> None:
            try:
                fmt = detect_format(d)
            except DatasetError:
                fmt = None
            if fmt is not None and d != root:
                try:
                    n = len(self.open_dataset(d))
                except RepSAMError:
                    n = 0
                found.append(DatasetInfo(str(d.relative_to(root)), d, fmt, n))
                return
            if depth >= max_depth:
                return
            for c in sorted(p for p in d.iterdir() if p.is_dir() and not p.name.startswith(".")):
                walk(c, depth + 1)

        walk(root, 0)
        return found

    def open_dataset(self, path: str | Path, *, split: str | None = None, camera: str | None = None) -> RGBDDataset:
        """Open (and keep open) a dataset under the data root."""
        p = self.resolve_data_path(path)
        key = (str(p), split, camera)
        with self._lock:
            if key not in self._datasets:
                self._datasets[key] = open_dataset(p, split=split, camera=camera)
            return self._datasets[key]

    def frame(self, dataset: RGBDDataset | str | Path, index: int) -> RGBDFrame:
        ds = dataset if isinstance(dataset, RGBDDataset) else self.open_dataset(dataset)
        return ds[index]

    def point_cloud(self, frame: RGBDFrame, *, stride: int = 1, max_points: int | None = None):
        return point_cloud(frame, stride=stride, max_points=max_points)


    # -- models -------------------------------------------------------------------------------------------
    def list_models(self) -> list[ModelEntry]:
        """Every model the studio can compare: configured bases (zero-shot), shipped adapters, finished runs."""
        return model_catalog(self.config.models, self.config.workspace)

    def _entry(self, name: str) -> ModelEntry:
        for e in self.list_models():
            if e.name == name:
                return e
        raise ModelError(f"unknown model {name!r}; available: {', '.join(e.name for e in self.list_models())}")

    def _base(self, base: str):
        with self._lock:
            if base not in self._bases:
                from backend.models.loading import load_model

                self._bases[base] = load_model(base, device=self.config.device,
                                               allow_random=base.startswith("random:"))
                self._base_locks[base] = threading.Lock()
            return self._bases[base], self._base_locks[base]

    def _predictor(self, name: str):
        """The shared predictor of a model (base loaded once; adapters attached once).

        The catalogue (which reads the workspace's run folders) is consulted only the first time a name is used,
        not on every click.
        """
        with self._lock:
            if name in self._predictors:
                return self._predictors[name]
        entry = self._entry(name)
        handle, lock = self._base(entry.base)
        from backend.models.cache import EmbeddingCache
        from backend.models.predictor import SamPredictor

        with self._lock:
            if self._cache is None:
                self._cache = EmbeddingCache(self.config.cache_size)
            adapter, fusion = None, None
            if entry.run_dir is not None:
                from backend.training.run import attach_run, read_config

                with lock:
                    if entry.name not in handle.adapters:
                        attach_run(handle, entry.run_dir, name=entry.name)
                adapter = entry.name
                fusion = entry.name if read_config(entry.run_dir).depth.enabled else None
            pred = SamPredictor(handle, adapter=adapter, embedding_transform=fusion, cache=self._cache)
            self._predictors[entry.name] = (pred, lock)
            return self._predictors[entry.name]

    def segment(self, frame: RGBDFrame, prompt, *, models: list[str], multimask: bool = False,
                refine: bool = True) -> dict[str, Any]:
        """Run each model's predictor on `frame` with `prompt` (a `backend.models.prompt.Prompt`).

        Returns {model name: MaskPrediction(masks bool[K,H,W], scores float[K], low_res_logits, timings,
        upscale)}; with `multimask=False` K = 1 for multi-point/box prompts and the best-scored of 3 for a single point.
        `refine`: each model's edge-aware mask upscale (sam-tiny's colour-guided filter; the real SAMs have
        none); False gives SAM's plain bilinear upscale of the same logits.
        The image embedding of (model, adapter, frame) is cached, so a new click only runs the decoder.
        """
        out: dict[str, Any] = {}
        # SAM's rule: one point is ambiguous (3 masks, keep the best-scored unless multimask); more is not.
        single = len(prompt.points) == 1 and prompt.box is None
        for name in models:
            pred, lock = self._predictor(name)
            with lock:
                pred.set_image(frame)
                p = pred.predict(prompt, multimask=single, refine=refine)
            if single and not multimask:
                k = int(np.argmax(p.scores))
                p = replace(p, masks=p.masks[k:k + 1], scores=p.scores[k:k + 1],
                            low_res_logits=p.low_res_logits[k:k + 1])
            out[name] = p
        return out

    def score_mask(self, frame: RGBDFrame, mask: np.ndarray) -> dict[str, float] | None:
        """IoU and boundary F1 (2 px) of `mask` bool[H,W] against the ground-truth instance it overlaps most.

        None when the frame has no labelled instance.
        """
        from backend.training.metrics import boundary_f1, iou

        ids = frame.instance_ids
        if len(ids) == 0:
            return None
        mask = np.asarray(mask, bool)
        overlap = np.bincount(frame.instances[mask].ravel(), minlength=int(ids.max()) + 1)
        overlap[0] = 0
        k = int(np.argmax(overlap)) if overlap.max() > 0 else int(ids[0])
        gt = frame.instances == k
        f1, _, _ = boundary_f1(mask, gt, tol_px=2.0)
        return {"iou": iou(mask, gt), "boundary_f1": f1, "instance_id": k}

    # -- analysis -----------------------------------------------------------------------------------------
    def cka_reports(self) -> list["SavedReport"]:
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

    def plan_ranks(self, report: Any, strategy: str = "regimes", **options: Any):
        """The LoRA rank plan implied by a report (`backend.analysis.allocation.plan_ranks`)."""
        from backend.analysis.allocation import plan_ranks

        if isinstance(report, SavedReport):
            report = report.report
        return plan_ranks(report, strategy, **options)

    def analyze_layers(self, model: str, source: str | Path, target: str | Path, **options: Any):
        """Run the analysis in this process (scripts); the studio submits a `cka` job instead."""
        from backend.analysis.layer_shift import analyze_layers

        entries = {e.name: e for e in self.list_models()}
        handle, lock = self._base(entries[model].base if model in entries else model)
        with lock:
            return analyze_layers(handle, self.resolve_data_path(source), self.resolve_data_path(target), **options)

    # -- jobs ---------------------------------------------------------------------------------------------
    @property
    def queue(self):
        """The workspace's job queue (`backend.jobs.client.JobQueue`)."""
        with self._lock:
            if self._queue is None:
                from backend.jobs.client import JobQueue

                self._queue = JobQueue(self.config.workspace)
            return self._queue

    def start_worker(self, *, concurrency: int = 1) -> None:
        """Start the local worker process (idempotent); it exits with this process."""
        with self._lock:
            if self._worker is None:
                self._worker = self.queue.start_worker(concurrency=concurrency)

    def submit_job(self, kind: str, config: dict[str, Any], *, priority: int = 0) -> int:
        """Validate and enqueue a job; returns its id (`JobError`/`ConfigError` when the config is bad).

        Kinds whose config has a `data_root` field get this engine's data root, and their dataset paths are
        checked against it here, before anything is stored.
        """
        config = dict(config)
        from backend.jobs.kinds import get_kind

        fields = getattr(get_kind(kind).config_class(), "__dataclass_fields__", {})
        if "data_root" in fields:
            config["data_root"] = str(self.config.data_root.resolve())
        for key in ("source", "target", "dataset"):
            value = config.get(key)
            if key in fields and isinstance(value, str) and value and not value.startswith("toy"):
                config[key] = ";".join(str(self.resolve_data_path(v)) for v in value.split(";") if v)
        return self.queue.submit(kind, config, priority=priority)

    def job(self, job_id: int):
        return self.queue.status(job_id)

    def jobs(self, *, limit: int = 100):
        return self.queue.list(limit=limit)

    def cancel_job(self, job_id: int):
        return self.queue.cancel(job_id)

    def job_metrics(self, job_id: int, *, name: str | None = None, after: int = 0):
        return self.queue.metrics(job_id, name=name, after=after)

    def job_log(self, job_id: int, *, lines: int = 200) -> list[str]:
        return self.queue.log_tail(job_id, lines=lines)

    # -- lifecycle ----------------------------------------------------------------------------------------
    def close(self) -> None:
        """Stop the worker process this engine started."""
        with self._lock:
            if self._worker is not None:
                self._worker.stop()
                self._worker = None

    def __enter__(self) -> "Engine":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

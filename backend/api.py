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
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from backend.analysis.allocation import RankPlan
from backend.config_json import JsonConfig, require, require_int, require_str, require_strings
from backend.data import RGBDDataset, RGBDFrame, detect_format
from backend.data import open_dataset as _open_dataset
from backend.data.recording.source import BAG_SUFFIXES
from backend.data.pointcloud import point_cloud as _point_cloud
from backend.errors import ConfigError, DatasetError, MissingReportError, RepSAMError
from backend.jobs.spec import JobState, JobStatus, MetricPoint
from backend.models.catalog import ModelEntry
from backend.models.methods import get_method, method_names
from backend.models.prediction import MaskPrediction
from backend.models.prefetch import Prefetch
from backend.models.prompt import Prompt
from backend.facade.analysis import AnalysisMixin, SavedReport
from backend.facade.evaluation import EvaluationInfo, EvaluationMixin
from backend.facade.interactive import InteractiveMixin
from backend.facade.sequences import SequenceMixin
from backend.facade.signals import SignalsMixin
from backend.paths import resolve_inside
from backend.sessions import AnnotationSession, list_sessions
from backend.training.config import AdapterConfig, DepthConfig, FinetuneConfig, LossConfig

__all__ = [
    "EngineConfig",
    "ModelEntry",
    "SavedReport",
    "EvaluationInfo",
    "Engine",
    "DatasetInfo",
    "Prefetch",
    "open_dataset",
    "frame",
    "point_cloud",
    "RepSAMError",
    "ConfigError",
    "MissingReportError",
    "Prompt",
    "MaskPrediction",
    "RankPlan",
    "JobState",
    "JobStatus",
    "MetricPoint",
    "FinetuneConfig",
    "AdapterConfig",
    "DepthConfig",
    "LossConfig",
    "AnnotationSession",
    "list_sessions",
    "studio_methods",
    "method_uses_rank_plan",
]


def studio_methods() -> tuple[str, ...]:
    """The adaptation methods the studio's fine-tune form offers: the registry's (backend.models.methods) marked
    `in_studio`, in its order."""
    return tuple(n for n in method_names() if get_method(n).in_studio)


def method_uses_rank_plan(method: str) -> bool:
    """Whether `method`'s per-block ranks come from a CKA RankPlan (RepSAM): it needs a CKA report of the base."""
    return get_method(method).rank_plan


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


BACKENDS = ("torch", "onnxruntime", "openvino", "onnxruntime-int8")  # what computes image embeddings


@dataclass
class EngineConfig(JsonConfig):
    """What a studio (or script) process runs on. Each field's help is also its `python app.py` flag's."""

    _tuples = ("models", "extra_roots")

    data_root: Path = field(default=Path("datasets"), metadata={
        "help": "datasets are listed and opened only under this folder"})
    workspace: Path = field(default=Path("sessions"), metadata={
        "help": "jobs database, runs, annotation sessions and caches"})
    models: tuple[str, ...] = field(default=("sam-tiny",), metadata={
        "help": "model to offer: a registry name (sam-tiny, sam-vit-b, ...) or a path to a real SAM checkpoint; "
                "repeatable (default: sam-tiny), besides the shipped adapters and the workspace's runs"})
    device: str = field(default="cpu", metadata={"help": "torch device for interactive inference"})
    cache_size: int = field(default=32, metadata={"help": "image embeddings kept in memory per model"})
    extra_roots: tuple[Path, ...] = field(default=(), metadata={
        "help": "further folders paths may point into (e.g. where real SAM checkpoints live)"})
    shipped_reports: bool = field(default=True, metadata={
        "help": "also offer the CKA reports shipped in bench/results/cka (besides the workspace's)"})
    disk_cache: bool = field(default=True, metadata={
        "help": "keep image embeddings on disk too (<workspace>/cache/embeddings), so reopening a dataset or "
                "restarting the studio does not recompute them"})
    threads: int | None = field(default=None, metadata={
        "help": "torch threads for interactive work (default: every core while no job runs in this workspace, half "
                "of them while one does)"})
    merged_adapters: bool = field(default=True, metadata={
        "help": "embed with each PEFT adapter merged into its own copy of the encoder (the same masks, faster; one "
                "more copy of the encoder's weights per adapter, ~11 MB for sam-tiny, ~360 MB for ViT-B); "
                "--no-merged-adapters: PEFT's unmerged forward on the one shared base"})
    backend: Literal["torch", "onnxruntime", "openvino", "onnxruntime-int8"] = field(default="torch", metadata={
        "help": "what computes image embeddings: torch, or the exported adapter-merged encoder in onnxruntime or "
                "OpenVINO, or its dynamic-int8 version in onnxruntime (exported once into <workspace>/cache/onnx; "
                "docs/results.md#cpu-backends)"})

    def __post_init__(self) -> None:
        c = "EngineConfig"
        require(self.backend in BACKENDS, c, "backend", f"must be one of {BACKENDS}, got {self.backend!r}")
        for name in ("data_root", "workspace"):
            require(isinstance(getattr(self, name), (str, Path)) and str(getattr(self, name)) != "", c, name,
                    f"must be a folder path, got {getattr(self, name)!r}")
            setattr(self, name, Path(getattr(self, name)))
        self.models = require_strings(self.models, c, "models", min_items=1, max_items=64)
        require(isinstance(self.extra_roots, (list, tuple)) and all(
            isinstance(p, (str, Path)) and str(p) != "" for p in self.extra_roots), c, "extra_roots",
            f"must be a list of folder paths, got {self.extra_roots!r}")
        self.extra_roots = tuple(Path(p) for p in self.extra_roots)
        require_str(self.device, c, "device", empty_ok=False, max_len=64)
        require_int(self.cache_size, c, "cache_size", lo=1, hi=100_000)
        require_int(self.threads, c, "threads", lo=1, hi=4096, none_ok=True)
        for name in ("shipped_reports", "disk_cache", "merged_adapters"):
            v = getattr(self, name)
            require(isinstance(v, bool), c, name, f"must be true or false, got {v!r}")


class Engine(InteractiveMixin, AnalysisMixin, EvaluationMixin, SequenceMixin, SignalsMixin):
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
        self._scorers: dict[int, tuple] = {}  # id(frame) -> (weakref to it, its FrameScorer)
        # one thread computes every background embedding (and the warm start): embeddings of one base model
        # serialise on its lock anyway, and torch uses the cores inside each forward pass
        self._embed_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="engine-embed")
        self._threads_checked = 0.0
        self._closed = False
        self._interactive = 0  # segment calls running: background prefetch waits for them
        self._interactive_cond = threading.Condition()

    # -- paths --------------------------------------------------------------------------------------------
    def resolve_data_path(self, path: str | Path) -> Path:
        """A user-typed dataset path, confined to the data root (and extra roots)."""
        return resolve_inside(path, [self.config.data_root, *self.config.extra_roots], what="dataset path")

    def resolve_workspace_path(self, path: str | Path) -> Path:
        """A user-typed output/session path, confined to the workspace."""
        return resolve_inside(path, [self.config.workspace], what="workspace path")

    # -- data ---------------------------------------------------------------------------------------------
    def list_datasets(self, *, max_depth: int = 3) -> list[DatasetInfo]:
        """Datasets found under the data root (a folder is reported once, at the top of its layout).

        Only what can be opened is listed: a folder (or symlink) that resolves outside the data root, or a
        dataset that does not open, is left out, so it never becomes the studio's default."""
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
                    return
                found.append(DatasetInfo(str(d.relative_to(root)), d, fmt, n))
                return
            if depth >= max_depth:
                return
            for f in sorted(p for p in d.iterdir() if p.is_file() and p.suffix in BAG_SUFFIXES):
                try:  # a recording (.bag / .mcap / .db3) is a dataset in one file
                    n = len(self.open_dataset(f))
                except RepSAMError:
                    n = 0
                found.append(DatasetInfo(str(f.relative_to(root)), f, "recording", n))
            for c in sorted(p for p in d.iterdir() if p.is_dir() and not p.name.startswith(".")):
                if c.resolve().is_relative_to(root):  # a symlink out of the data root cannot be opened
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

    def point_cloud(self, frame: RGBDFrame, *, stride: int = 1, max_points: int | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return point_cloud(frame, stride=stride, max_points=max_points)

    def frame_index(self, dataset: str | Path, frame_id: str) -> int:
        """The index of the frame with id `frame_id` in `dataset` (all splits), e.g. from an evaluation record."""
        ids = self.open_dataset(dataset).ids
        try:
            return ids.index(str(frame_id))
        except ValueError:
            raise DatasetError(f"{dataset} has no frame {frame_id!r}; was the dataset regenerated since?") from None

    def has_depth(self, dataset: str | Path) -> bool:
        """Whether the first frame of a dataset has any valid depth (what depth fusion needs)."""
        if str(dataset) == "toy":
            return True
        try:
            ds = self.open_dataset(dataset)
            return len(ds) > 0 and bool((ds[0].depth > 0).any())
        except RepSAMError:
            return False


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
        """Start the local worker process (idempotent); it exits with this process.

        Its jobs read datasets only under this engine's data root (and extra roots) and models only from the
        workspace, the shipped adapters and the extra roots: the roots are the worker's, never a job's."""
        with self._lock:
            if self._worker is None:
                roots = (self.config.data_root, *self.config.extra_roots)
                self._worker = self.queue.start_worker(concurrency=concurrency, data_roots=roots,
                                                       model_roots=self.config.extra_roots)

    def submit_job(self, kind: str, config: dict[str, Any], *, priority: int = 0) -> int:
        """Validate and enqueue a job; returns its id (`JobError`/`ConfigError` when the config is bad).

        Dataset paths are checked against this engine's data root here, before anything is stored (the worker
        checks them again against its own roots); every other field is validated by the kind's config class,
        so a websocket client that bypasses the form's limits gets the same `ConfigError` as the CLI.
        """
        if not isinstance(config, dict):
            raise ConfigError(f"a job config must be a JSON object, got {type(config).__name__}")
        config = dict(config)
        from backend.jobs.kinds import get_kind

        fields = getattr(get_kind(kind).config_class(), "__dataclass_fields__", {})
        for key in ("source", "target", "dataset"):
            value = config.get(key)
            if key in fields and isinstance(value, str) and value and not value.startswith("toy"):
                config[key] = ";".join(str(self.resolve_data_path(v)) for v in value.split(";") if v)
        return self.queue.submit(kind, config, priority=priority)

    def submit_finetune(self, config: FinetuneConfig, *, priority: int = 0) -> int:
        """Queue a fine-tune of `config` in this engine's workspace; returns the job id.

        The dataset path is confined to the data root (or the workspace, for an exported annotation session)
        and the run lands in this engine's workspace whatever `config.workspace` said."""
        if not isinstance(config, FinetuneConfig):
            raise ConfigError(f"submit_finetune takes a FinetuneConfig, got {type(config).__name__}")
        d = config.to_dict()
        d["workspace"] = str(self.config.workspace.resolve())
        ds = str(d["dataset"])
        if ds != "toy":
            try:
                d["dataset"] = str(self.resolve_workspace_path(ds)) if Path(ds).is_absolute() else \
                    str(self.resolve_data_path(ds))
            except RepSAMError:
                d["dataset"] = str(self.resolve_data_path(ds))
        FinetuneConfig.from_dict(d)  # still valid after the rewrite
        return self.queue.submit("finetune", d, priority=priority)

    def job(self, job_id: int) -> JobStatus:
        return self.queue.status(job_id)

    def jobs(self, *, limit: int = 100) -> list[JobStatus]:
        return self.queue.list(limit=limit)

    def cancel_job(self, job_id: int) -> Any:
        return self.queue.cancel(job_id)

    def job_metrics(self, job_id: int, *, name: str | None = None, after: int = 0) -> list[MetricPoint]:
        return self.queue.metrics(job_id, name=name, after=after)

    def job_log(self, job_id: int, *, lines: int = 200) -> list[str]:
        return self.queue.log_tail(job_id, lines=lines)

    def suite_progress(self) -> list[dict[str, Any]]:
        """Experiment suites run as `experiment_cell` jobs in this workspace, newest first: cells done / running /
        queued / failed, mean cell time and ETA (`backend.study.suite_progress.SuiteProgress` fields), plus
        "line", the one-line summary the CLI prints."""
        from backend.study.suite_progress import format_progress, suite_progress

        return [{**p.to_dict(), "line": format_progress(p)}
                for p in suite_progress(self.queue.list(kind="experiment_cell"))]

    # -- lifecycle ----------------------------------------------------------------------------------------
    def close(self) -> None:
        """Stop the worker process this engine started and the background embedding thread."""
        self._closed = True
        self._embed_pool.shutdown(wait=False, cancel_futures=True)
        with self._lock:
            if self._worker is not None:
                self._worker.stop()
                self._worker = None

    def __enter__(self) -> "Engine":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

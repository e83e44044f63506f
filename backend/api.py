"""The narrow facade the studio and scripts use to reach the engine.

Two levels:
- module functions for stateless work (`open_dataset`, `frame`, `point_cloud`, ...);
- `Engine`, one object per studio process holding what is shared on purpose (the configured roots, the loaded
  models with their embedding cache, the job queue). The UI talks to the engine only through it.

Every user-typed path goes through `Engine.resolve_data_path` / `resolve_workspace_path` and so stays inside the
configured data and workspace roots.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from backend.analysis.allocation import RankPlan
from backend.data import RGBDDataset, RGBDFrame, detect_format
from backend.data import open_dataset as _open_dataset
from backend.data.pointcloud import point_cloud as _point_cloud
from backend.errors import ConfigError, DatasetError, MissingReportError, ModelError, RepSAMError
from backend.jobs.spec import JobState, JobStatus, MetricPoint
from backend.models.catalog import ModelEntry, model_catalog
from backend.models.prediction import MaskPrediction
from backend.models.prefetch import Prefetch, weights_identity
from backend.models.prompt import Prompt
from backend.paths import resolve_inside
from backend.sessions import AnnotationSession, list_sessions
from backend.training.config import AdapterConfig, DepthConfig, FinetuneConfig, LossConfig

_REPO = Path(__file__).resolve().parent.parent

__all__ = [
    "EngineConfig",
    "ModelEntry",
    "SavedReport",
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
]

log = logging.getLogger("repsam.engine")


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
        disk_cache: keep image embeddings on disk too (<workspace>/cache/embeddings), so reopening a dataset or
            restarting the studio does not recompute them.
        threads: torch threads for interactive work (embeddings, decoding); None = every core while no job
            runs in this workspace, half of them while one does (the worker trains on the same machine).
    """

    data_root: Path = Path("datasets")
    workspace: Path = Path("sessions")
    models: tuple[str, ...] = ("sam-tiny",)
    device: str = "cpu"
    cache_size: int = 32
    extra_roots: tuple[Path, ...] = field(default_factory=tuple)
    shipped_reports: bool = True
    disk_cache: bool = True
    threads: int | None = None

    def __post_init__(self) -> None:
        self.data_root = Path(self.data_root)
        self.workspace = Path(self.workspace)
        self.models = tuple(self.models)
        self.extra_roots = tuple(Path(p) for p in self.extra_roots)
        if self.cache_size < 1:
            raise ValueError(f"EngineConfig.cache_size must be >= 1, got {self.cache_size}")
        if not self.models:
            raise ValueError("EngineConfig.models must name at least one model")
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"EngineConfig.threads must be None or >= 1, got {self.threads}")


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

    def point_cloud(self, frame: RGBDFrame, *, stride: int = 1, max_points: int | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return point_cloud(frame, stride=stride, max_points=max_points)

    def has_depth(self, dataset: str | Path) -> bool:
        """Whether the first frame of a dataset has any valid depth (what depth fusion needs)."""
        if str(dataset) == "toy":
            return True
        try:
            ds = self.open_dataset(dataset)
            return len(ds) > 0 and bool((ds[0].depth > 0).any())
        except RepSAMError:
            return False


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

    @property
    def embedding_cache_dir(self) -> Path | None:
        """Where image embeddings are kept on disk (None: memory only)."""
        return self.config.workspace / "cache" / "embeddings" if self.config.disk_cache else None

    def _embedding_cache(self):
        with self._lock:
            if self._cache is None:
                from backend.models.cache import EmbeddingCache

                self._cache = EmbeddingCache(self.config.cache_size, disk_dir=self.embedding_cache_dir)
            return self._cache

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
        cache = self._embedding_cache()
        from backend.models.predictor import SamPredictor

        with self._lock:
            if name in self._predictors:
                return self._predictors[name]
            adapter, fusion, identity = None, None, ""
            if entry.run_dir is not None:
                from backend.training.run import attach_run, read_config

                with lock:
                    if entry.name not in handle.adapters:
                        attach_run(handle, entry.run_dir, name=entry.name)
                adapter = entry.name
                fusion = entry.name if read_config(entry.run_dir).depth.enabled else None
                identity = weights_identity(entry.run_dir)
            pred = SamPredictor(handle, adapter=adapter, embedding_transform=fusion, cache=cache, identity=identity,
                                executor=self._embed_pool)
            self._predictors[entry.name] = (pred, lock)
            return self._predictors[entry.name]

    def _tune_threads(self) -> None:
        """Interactive work may use every core while no job runs here; half of them while one does."""
        if self.config.threads is not None:
            want = self.config.threads
        else:
            now = time.monotonic()
            if now - self._threads_checked < 2.0:
                return
            self._threads_checked = now
            cores = os.cpu_count() or 1
            try:
                busy = self._queue is not None and any(j.state == JobState.RUNNING for j in self.jobs(limit=20))
            except Exception:  # noqa: BLE001 - a locked store must not stop a click
                busy = False
            want = max(1, cores // 2) if busy else cores
        import torch

        if torch.get_num_threads() != want:
            torch.set_num_threads(want)

    def warm_up(self, models: Sequence[str] | None = None) -> Future:
        """Load `models` (default: every configured base and shipped adapter) in the background.

        Returns a Future of the names loaded; a model that fails to load is logged and skipped (the first click
        on it reports the error)."""
        names = list(models) if models is not None else [
            e.name for e in self.list_models() if e.run_dir is None or e.kind in ("lora", "repsam")]

        def work() -> list[str]:
            loaded = []
            for n in names:
                try:
                    self._predictor(n)
                    loaded.append(n)
                except Exception:  # noqa: BLE001
                    log.exception("warm start: loading %s failed", n)
            return loaded

        return self._embed_pool.submit(work)

    def prefetch(self, frame: RGBDFrame, models: Sequence[str], *, background: bool = False) -> Prefetch:
        """Compute the image embeddings of `frame` for `models` in the background (cached, also on disk).

        Returns a `Prefetch`: cancel it when the frame is left; `on_ready` runs when all are ready. A click on the
        frame meanwhile waits for its model's running embedding instead of computing it twice.
        `background=True` (e.g. the next frame): each embedding starts only while no `segment` call runs, so
        it delays a click by at most the one embedding already running."""
        job = Prefetch(models)

        def one(name: str) -> None:
            if job.cancelled:
                return
            if background:
                with self._interactive_cond:
                    while self._interactive and not job.cancelled and not self._closed:
                        self._interactive_cond.wait(0.5)
                if job.cancelled:
                    return
            t0 = time.perf_counter()
            try:
                self._tune_threads()
                pred, _ = self._predictor(name)
                _, hit = pred.embed(frame)
            except Exception as e:  # noqa: BLE001 - reported through the Prefetch (and again on the click)
                log.warning("prefetching %s failed: %s", name, e)
                job._finish(name, None, e)
                return
            job._finish(name, 0.0 if hit else (time.perf_counter() - t0) * 1e3, None)

        if self._closed:
            return job
        job._futures = [self._embed_pool.submit(one, n) for n in models]
        if not models:
            job._finish("", 0.0, None)
        return job

    def is_embedded(self, frame: RGBDFrame, model: str) -> bool:
        """Whether `model`'s embedding of `frame` is cached (a click then runs only the decoder)."""
        with self._lock:
            entry = self._predictors.get(model)
        return entry is not None and entry[0].is_cached(frame)

    def segment(self, frame: RGBDFrame, prompt: Prompt, *, models: Sequence[str], multimask: bool = False,
                refine: bool = True, mask_inputs: dict[str, np.ndarray] | None = None
                ) -> dict[str, MaskPrediction]:
        """Run each model's predictor on `frame` with `prompt`.

        Args:
            prompt: points (x, y) / labels / box XYXY in frame pixels.
            models: names from `list_models`.
            multimask: for a single point (SAM's ambiguous case) return all 3 candidates, best-scored first by
                `MaskPrediction.best` / `ranked`; otherwise (and for every other prompt) K = 1, the best one.
            refine: each model's edge-aware mask upscale (sam-tiny's colour-guided filter; the real SAMs have
                none); False gives SAM's plain bilinear upscale of the same logits.
            mask_inputs: {model: float[h, w] low-res logits of its previous mask} for a corrective click (SAM's
                iterative refinement: the previous prediction's `low_res_logits[k]`).

        Returns:
            {model: MaskPrediction} with masks bool[K, H, W] at the frame's resolution.
        The image embedding of (model, adapter, frame) is cached, so a new click only runs the decoder.
        """
        with self._interactive_cond:
            self._interactive += 1
        try:
            return self._segment(frame, prompt, models, multimask, refine, mask_inputs)
        finally:
            with self._interactive_cond:
                self._interactive -= 1
                self._interactive_cond.notify_all()

    def _segment(self, frame, prompt, models, multimask, refine, mask_inputs) -> dict[str, MaskPrediction]:
        self._tune_threads()
        out: dict[str, MaskPrediction] = {}
        for name in models:
            pred, lock = self._predictor(name)
            p = prompt
            logits = (mask_inputs or {}).get(name)
            if logits is not None and logits.shape == (pred.model.low_res_size,) * 2:
                p = prompt.with_mask(np.asarray(logits, np.float32))
            # SAM's rule: one point is ambiguous (3 masks); more points, a box or a mask input are not.
            single = len(p.points) == 1 and p.box is None and p.mask_input is None
            with lock:
                pred.set_image(frame)
                r = pred.predict(p, multimask=single, refine=refine)
            out[name] = r if (multimask or r.k == 1) else r.only(r.best)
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

"""The interactive half of the `Engine` facade: the model catalogue, shared predictors with their embedding cache,
background prefetch and segmentation (a mixin of `backend.api.Engine`; the UI reaches it through that class)."""

from __future__ import annotations

import logging
import os
import threading
import time
import weakref
from collections.abc import Sequence
from concurrent.futures import Future
from dataclasses import replace
from pathlib import Path

import numpy as np

from backend.data import RGBDFrame
from backend.errors import ModelError
from backend.jobs.spec import JobState
from backend.models.catalog import ModelEntry, model_catalog
from backend.models.prediction import MaskPrediction
from backend.models.prefetch import Prefetch, weights_identity
from backend.models.prompt import Prompt

__all__ = ["InteractiveMixin", "interactive_threads"]

log = logging.getLogger("repsam.engine")


def interactive_threads(cores: int, *, job_running: bool, load: float) -> int:
    """Torch threads for interactive work (embeddings, decoding): every core on a free machine, half of them while
    a job of this workspace runs, one when the machine is oversubscribed (a 1-minute load average above 2 x cores + 1:
    OpenMP's threads then wait on each other; a sam-tiny embedding of a 640x480 frame took 9.5 s on 1 thread and
    30 s on 2 at load 16 on 2 cores). The studio's own work counts in the load (two torch threads, the server, a
    prefetch: load 3-3.5 on 2 cores with nothing else running), so a lower bar would make it slow itself down: with
    `cores + 1` the cached click of bench/bench_studio.py took 2.2x as long."""
    if load > 2 * cores + 1:
        return 1
    return max(1, cores // 2) if job_running else cores


class InteractiveMixin:
    """Models, predictors, prefetch and segmentation of an `Engine` (state set up by `Engine.__init__`)."""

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
            encoder = None
            if self.config.backend != "torch":
                from backend.export.encoder import OnnxEncoder, encoder_folder

                folder = encoder_folder(self.config.workspace / "cache" / "onnx", handle.model_id, identity or "base")
                with lock:
                    encoder = OnnxEncoder(handle, adapter, folder, engine=self.config.backend)
            elif adapter is not None and self.config.merged_adapters:
                from backend.models.merged import MergedEncoder

                encoder = MergedEncoder(handle, adapter)
                log.info("%s: adapter merged into a copy of the encoder (%.1f MB)", name, encoder.nbytes / 2**20)
            pred = SamPredictor(handle, adapter=adapter, embedding_transform=fusion, cache=cache, identity=identity,
                                executor=self._embed_pool, encoder=encoder)
            self._predictors[entry.name] = (pred, lock)
            return self._predictors[entry.name]

    def _tune_threads(self) -> None:
        """Interactive work's torch threads (`interactive_threads`), checked at most every 2 s."""
        if self.config.threads is not None:
            want = self.config.threads
        else:
            now = time.monotonic()
            if now - self._threads_checked < 2.0:
                return
            self._threads_checked = now
            try:
                busy = self._queue is not None and any(j.state == JobState.RUNNING for j in self.jobs(limit=20))
            except Exception:  # noqa: BLE001 - a locked store must not stop a click
                busy = False
            want = interactive_threads(os.cpu_count() or 1, job_running=busy, load=os.getloadavg()[0])
        import torch

        if torch.get_num_threads() != want:
            torch.set_num_threads(want)

    def warm_up(self, models: Sequence[str] | None = None) -> Future:
        """Load `models` (default: every configured base and shipped adapter) in the background.

        Returns a Future of the names loaded; a model that fails to load is logged and skipped (the first click
        on it reports the error)."""
        names = list(models) if models is not None else [
            e.name for e in self.list_models() if e.run_dir is None or e.kind in ("lora", "repsam", "repsam-rgb")]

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
                refine: bool = True, mask_inputs: dict[str, np.ndarray] | None = None, score: bool = False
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
            score: also score every candidate against the frame's ground truth (IoU and boundary F1, 2 px, vs the
                instance it overlaps most) into `MaskPrediction.metrics`, so the studio needs no second call; the
                frame's ground-truth work is shared by every model and candidate.

        Returns:
            {model: MaskPrediction} with masks bool[K, H, W] at the frame's resolution.
        The image embedding of (model, adapter, frame) is cached, so a new click only runs the decoder.
        """
        with self._interactive_cond:
            self._interactive += 1
        try:
            out = self._segment(frame, prompt, models, multimask, refine, mask_inputs)
            if score:
                scorer = self._scorer(frame)
                out = {n: replace(p, metrics=tuple(scorer.score(m) for m in p.masks)) for n, p in out.items()}
            return out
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

    def segment_everything(self, frame: RGBDFrame, model: str, *, config: dict | None = None) -> list[dict]:
        """Every object `model` finds on `frame`: SAM's automatic mask generator (`backend.models.everything`,
        Meta's algorithm and defaults) over the cached image embedding.

        Args:
            config: `EverythingConfig` fields (points_per_side, pred_iou_thresh, ...); None = Meta's defaults.

        Returns:
            Masks, best first: {"segmentation" bool[H, W], "area", "bbox" XYWH, "predicted_iou",
            "stability_score", "point_coords"}.
        """
        from backend.models.everything import EverythingConfig, segment_everything

        cfg = EverythingConfig.from_dict(config or {})
        self._tune_threads()
        pred, lock = self._predictor(model)
        with lock:
            pred.set_image(frame)
            return segment_everything(pred, cfg)

    def score_mask(self, frame: RGBDFrame, mask: np.ndarray) -> dict[str, float] | None:
        """IoU and boundary F1 (2 px) of `mask` bool[H,W] against the ground-truth instance it overlaps most.

        None when the frame has no labelled instance. (A click's masks come scored from `segment(score=True)`.)
        """
        return self._scorer(frame).score(mask)

    def _scorer(self, frame: RGBDFrame):
        """The `FrameScorer` of `frame`, kept while the frame object lives (a few frames: one per open tab)."""
        from backend.evaluation.frame_scores import FrameScorer

        with self._lock:
            scorers = self._scorers
            for key in [k for k, (ref, _) in scorers.items() if ref() is None]:
                del scorers[key]
            hit = scorers.get(id(frame))
            if hit is not None and hit[0]() is frame:
                return hit[1]
        scorer = FrameScorer(frame.instances)
        with self._lock:
            while len(scorers) >= 8:
                del scorers[next(iter(scorers))]
            scorers[id(frame)] = (weakref.ref(frame), scorer)
        return scorer


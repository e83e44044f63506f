"""SAM's two-step predictor: `set_image` computes (or fetches) the image embedding, `predict` decodes prompts.

    predictor = SamPredictor(load_model("sam-tiny"), cache=EmbeddingCache())
    predictor.set_image(frame)                        # expensive once per (model, adapter, frame)
    pred = predictor.predict(Prompt.point(320, 240))  # cheap, per click
    pred = predictor.predict(prompt.with_mask(pred.low_res_logits[pred.best]))  # iterative refinement

Coordinates are original-image pixels (x, y); the resize-longest-side + pad happens inside (preprocess.py) and
masks come back at the frame's full resolution: upscaled through the model's colour-guided filter where it has
one (sam-tiny; `refine.py`), else bilinearly as SAM does. Decoding goes through SamModel's own prompt path
(`model(image_embeddings=..., input_points=..., ...)`) in model-input pixel coordinates.
"""

from __future__ import annotations

import hashlib
import threading
import time
from collections import OrderedDict
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from backend.data.frame import RGBDFrame
from backend.errors import ModelError, PromptError
from backend.models.cache import EmbeddingCache, EmbeddingKey
from backend.models.handle import EmbeddingTransform, LoadedModel
from backend.models.prediction import MaskPrediction
from backend.models.preprocess import InputGeometry, geometry, prepare_image, to_input_boxes, to_input_coords
from backend.models.prompt import Prompt
from backend.models.refine import GuidedRefineConfig, GuideStats, frame_masks, guide_stats

__all__ = ["ACTIVE", "MaskPrediction", "SamPredictor", "image_hash"]


class _Active:
    def __repr__(self) -> str:
        return "ACTIVE"


ACTIVE: Any = _Active()
"""Adapter choice meaning "whatever `LoadedModel.active_adapter` is when the image is set"."""


@dataclass(frozen=True)
class _ImageState:
    key: EmbeddingKey
    adapter: str | None
    embedding: torch.Tensor
    geo: InputGeometry
    embed_ms: float
    cache_hit: bool
    guide: GuideStats | None = None


def image_hash(rgb: np.ndarray) -> str:
    """Content hash of a plain uint8[H, W, 3] image (frames use `RGBDFrame.content_hash()`)."""
    h = hashlib.blake2b(digest_size=16)
    h.update(np.ascontiguousarray(rgb).tobytes())
    h.update(repr(rgb.shape).encode())
    return "rgb:" + h.hexdigest()


class SamPredictor:
    """Embed an image once, then decode many prompts against it.

    Args:
        model: the loaded model (shared across predictors; its lock serialises forward passes).
        adapter: PEFT adapter to use, None for zero-shot, or `ACTIVE` (the model's active adapter at set_image).
        embedding_transform: applied to the embedding before decoding (`ACTIVE`, the default, = the model's
            `active_fusion`, None unless a depth run was loaded): the name of a depth-fusion head attached to
            the model, or a callable `(embeddings [1,C,h,w], frame | None) -> [1,C,h,w]` (its `cache_id`
            attribute, or else its identity, is part of the cache key).
        cache: embedding cache (shared across predictors is fine); a private 8-entry one when None.
        refine: how masks are upscaled to the frame: `ACTIVE` (the default) = the model's own
            (`LoadedModel.mask_refine`: the colour-guided filter of `backend.models.refine` for sam-tiny, SAM's
            bilinear upscale for the real SAMs), a `GuidedRefineConfig`, or None for the bilinear upscale.
        identity: a stable id of the adapter and transform weights (e.g. a hash of their files), added to the
            cache key. In-process version counters restart at 1 in every process, so an on-disk cache shared
            across restarts needs it to tell two different adapters of one name apart.
        executor: where `prefetch` runs (e.g. one thread shared by every predictor of a process); a private
            one-thread pool when None.
        encoder: computes the image embedding instead of the model's own encoder forward: a callable
            `pixels float[1, 3, S, S] -> float[1, C, g, g]` with an `adapter` attribute (the adapter it embeds
            under, which must be this predictor's) and a `cache_id` ("" = the same embeddings as the model's own,
            e.g. `backend.models.merged.MergedEncoder`; else part of the cache key, e.g. an int8 graph's).
    """

    def __init__(self, model: LoadedModel, *, adapter: str | None = ACTIVE,
                 embedding_transform: str | EmbeddingTransform | None | _Active = ACTIVE,
                 cache: EmbeddingCache | None = None,
                 refine: GuidedRefineConfig | None | _Active = ACTIVE, identity: str = "",
                 executor: Executor | None = None, encoder: Any = None) -> None:
        if not isinstance(model, LoadedModel):
            raise ModelError(f"SamPredictor needs a LoadedModel (from load_model), got {type(model).__name__}")
        self.model = model
        self.adapter = adapter
        if adapter is not ACTIVE:
            model.adapter_id(adapter)  # raises for an unknown adapter
        if embedding_transform is ACTIVE:
            embedding_transform = model.active_fusion
        self.transform = model.embedding_transform(embedding_transform) if isinstance(embedding_transform, str) \
            else embedding_transform
        if self.transform is not None and model.embedding_channels != model.output_channels:
            raise ModelError(f"{model.info.label} keeps more than SAM's image embedding in its embedding (HQ-SAM's "
                             f"early ViT features, SAM 2's high-resolution maps: {model.embedding_channels} channels); "
                             "embedding transforms such as depth fusion take SAM's embedding only: use a SAM model "
                             "(sam-tiny, sam-vit-*) for depth runs")
        self.cache = cache if cache is not None else EmbeddingCache(8)
        self.refine: GuidedRefineConfig | None = model.mask_refine if refine is ACTIVE else refine  # type: ignore[assignment]
        if self.refine is not None and not isinstance(self.refine, GuidedRefineConfig):
            raise ModelError(f"SamPredictor(refine=...) takes a GuidedRefineConfig or None, got {type(refine).__name__}")
        self.identity = str(identity)
        if encoder is not None and (adapter is ACTIVE or getattr(encoder, "adapter", None) != adapter):
            raise ModelError(f"the predictor's encoder embeds under adapter {getattr(encoder, 'adapter', None)!r} but "
                             f"the predictor uses {adapter!r}: pass the same adapter to both (not ACTIVE)")
        self.encoder = encoder
        self._guides: OrderedDict[tuple[str, GuidedRefineConfig], GuideStats] = OrderedDict()
        self._guides_lock = threading.Lock()
        self._state: _ImageState | None = None
        self._inflight: dict[EmbeddingKey, Future] = {}
        self._inflight_lock = threading.Lock()
        self._shared_executor = executor
        self._executor: ThreadPoolExecutor | None = None

    # ---- embedding ----------------------------------------------------------------------------------------------
    @property
    def is_image_set(self) -> bool:
        return self._state is not None

    @property
    def image_embedding(self) -> torch.Tensor:
        """float[1, C, h, w] embedding of the current image (after the embedding transform)."""
        return self._require().embedding

    def _transform_id(self) -> str:
        if self.transform is None:
            return ""
        return str(getattr(self.transform, "cache_id", None) or f"{type(self.transform).__qualname__}@{id(self.transform):x}")

    def _resolve(self, image: RGBDFrame | np.ndarray) -> tuple[np.ndarray, RGBDFrame | None, str]:
        if isinstance(image, RGBDFrame):
            return image.rgb, image, image.content_hash()
        rgb = np.asarray(image)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ModelError(f"set_image needs an RGBDFrame or a uint8[H, W, 3] RGB image, got {rgb.dtype}{list(rgb.shape)}")
        if self.transform is not None:
            raise ModelError("this predictor's embedding transform needs a frame (e.g. depth for depth fusion): "
                             "pass an RGBDFrame to set_image, not a bare RGB array")
        return rgb, None, image_hash(rgb)

    def _keys(self, chash: str) -> tuple[str | None, EmbeddingKey, EmbeddingKey]:
        adapter = self.model.active_adapter if self.adapter is ACTIVE else self.adapter
        aid = self.model.adapter_id(adapter)
        if self.identity:
            aid = f"{aid}@{self.identity}"
        # the image transform: resize-longest-side to the model's input size, SAM's normalisation, zero pad (SAM 2:
        # a square resize, keyed by its family too)
        enc = str(getattr(self.encoder, "cache_id", "") or "")
        resize = f"{self.model.spec.family}|resize-square" if self.model.square_input else "resize-longest"
        raw = EmbeddingKey(self.model.model_id, aid, chash,
                           f"{resize}:{self.model.image_size}" + (f"|{enc}" if enc else ""))
        tid = self._transform_id()
        return adapter, raw, (raw._replace(transform=f"{raw.transform}|{tid}") if tid else raw)

    def _embedding_shape(self) -> tuple[int, int, int, int]:
        """(1, C, grid, grid): the only shape of embedding the mask decoder takes (a cached one of another is a miss)."""
        g = self.model.embedding_grid
        return (1, self.model.embedding_channels, g, g)

    def _compute(self, adapter: str | None, raw_key: EmbeddingKey, key: EmbeddingKey, rgb: np.ndarray,
                 frame: RGBDFrame | None) -> torch.Tensor:
        m = self.model
        emb = self.cache.get(raw_key, shape=self._embedding_shape()) if key != raw_key else None
        if emb is None and self.encoder is not None:  # its own weights: the model's lock is not needed
            pixels, _ = prepare_image(rgb, m.image_size, square=m.square_input)
            emb = self.encoder(pixels[None].to(m.device, m.dtype)).to(m.device, m.dtype)
            if key != raw_key:
                self.cache.put(raw_key, emb)
        with m.using(adapter) as sam, torch.no_grad():
            if emb is None:
                pixels, _ = prepare_image(rgb, m.image_size, square=m.square_input)
                emb = sam.get_image_embeddings(pixels[None].to(m.device, m.dtype))
                if key != raw_key:
                    self.cache.put(raw_key, emb)
            if self.transform is not None:
                emb = self.transform(emb.to(m.device, m.dtype), frame)
        return self.cache.put(key, emb)

    def _ensure(self, adapter: str | None, raw_key: EmbeddingKey, key: EmbeddingKey, rgb: np.ndarray,
                frame: RGBDFrame | None) -> tuple[torch.Tensor, bool]:
        """The embedding of `key` and whether it was ready in the cache when asked (False also when this call
        waited for another thread's running computation of it).

        One computation per key at a time: a caller finding another thread computing the same key waits for it
        instead of computing it twice (a click arriving during its frame's prefetch)."""
        emb = self.cache.get(key, shape=self._embedding_shape())
        if emb is not None:
            return emb, True
        with self._inflight_lock:
            fut = self._inflight.get(key)
            owner = fut is None
            if owner:
                fut = self._inflight[key] = Future()
                fut.set_running_or_notify_cancel()
        if not owner:
            try:
                return fut.result(), False
            except Exception:  # noqa: BLE001 - the other computation failed: try once more here, raising our own error
                return self._compute(adapter, raw_key, key, rgb, frame), False
        try:
            emb = self._compute(adapter, raw_key, key, rgb, frame)
        except BaseException as e:
            fut.set_exception(e)
            raise
        else:
            fut.set_result(emb)
        finally:
            with self._inflight_lock:
                self._inflight.pop(key, None)
        return emb, False

    def embed(self, image: RGBDFrame | np.ndarray) -> tuple[torch.Tensor, bool]:
        """Compute (or fetch) the embedding of `image` into the cache without making it the current image.

        Thread-safe. Returns (embedding float[1, C, h, w], whether it was already cached)."""
        rgb, frame, chash = self._resolve(image)
        adapter, raw_key, key = self._keys(chash)
        return self._ensure(adapter, raw_key, key, rgb, frame)

    def is_cached(self, image: RGBDFrame | np.ndarray) -> bool:
        """Whether the embedding of `image` is in the cache (memory or disk)."""
        _, _, chash = self._resolve(image)
        return self._keys(chash)[2] in self.cache

    def set_image(self, image: RGBDFrame | np.ndarray) -> dict[str, Any]:
        """Compute or fetch the image embedding of `image` (an RGBDFrame, or a uint8[H, W, 3] RGB array).

        Returns:
            {"embed_ms": wall time in ms, "cache_hit": whether it was in the cache (e.g. a finished prefetch);
            False when it was computed here or still being prefetched (then this call waited for it)}.
        """
        rgb, frame, chash = self._resolve(image)
        adapter, raw_key, key = self._keys(chash)
        t0 = time.perf_counter()
        emb, hit = self._ensure(adapter, raw_key, key, rgb, frame)
        guide = self._guide(chash, rgb)
        ms = (time.perf_counter() - t0) * 1e3
        geo = geometry((int(rgb.shape[0]), int(rgb.shape[1])), self.model.image_size, square=self.model.square_input)
        self._state = _ImageState(key, adapter, emb, geo, ms, hit, guide)
        return {"embed_ms": ms, "cache_hit": hit}

    def _guide(self, chash: str, rgb: np.ndarray) -> GuideStats | None:
        """The refinement's per-frame statistics (a few ms; the last 4 frames' are kept)."""
        if self.refine is None:
            return None
        k = (chash, self.refine)
        with self._guides_lock:
            g = self._guides.get(k)
        if g is None:
            g = guide_stats(rgb, self.refine)
        with self._guides_lock:
            self._guides[k] = g
            self._guides.move_to_end(k)
            while len(self._guides) > 4:
                self._guides.popitem(last=False)
        return g

    def prefetch(self, image: RGBDFrame | np.ndarray) -> Future:
        """Start computing the embedding of `image` (e.g. the next frame) on a background thread.

        Returns a Future resolving to the embedding; a later `set_image(image)` waits for it instead of recomputing.
        Cancelling the Future before it starts drops the work.
        """
        rgb, frame, chash = self._resolve(image)
        adapter, raw_key, key = self._keys(chash)
        if key in self.cache:
            fut: Future = Future()
            fut.set_result(self.cache.get(key, shape=self._embedding_shape()))
            return fut
        ex = self._shared_executor
        if ex is None:
            with self._inflight_lock:
                if self._executor is None:
                    self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sam-prefetch")
                ex = self._executor
        return ex.submit(lambda: self._ensure(adapter, raw_key, key, rgb, frame)[0])

    def reset_image(self) -> None:
        """Forget the current image (the cache keeps its embedding)."""
        self._state = None

    def close(self) -> None:
        """Stop the private prefetch thread (waits for a running prefetch); a shared executor is its owner's."""
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None

    def __enter__(self) -> "SamPredictor":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- decoding -----------------------------------------------------------------------------------------------
    def _require(self) -> _ImageState:
        if self._state is None:
            raise ModelError("no image is set: call predictor.set_image(frame) before predict(prompt)")
        return self._state

    @property
    def geometry(self) -> InputGeometry:
        """How the current image maps onto the model input (sizes; `preprocess.InputGeometry`)."""
        return self._require().geo

    def decode_points(self, input_coords: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Decode N single positive points at once (one prompt each, SAM's 3 masks per prompt): the batched
        decoding of "segment everything".

        Args:
            input_coords: float[N, 2] (x, y) in MODEL-INPUT pixels (already resized, as Meta's `predict_torch`).

        Returns:
            (low-res logits float32[N, 3, h, w], predicted IoU float32[N, 3]), on the CPU.
        """
        state = self._require()
        m = self.model
        pts = torch.as_tensor(np.asarray(input_coords, np.float64), dtype=m.dtype, device=m.device)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise PromptError(f"decode_points takes float[N, 2] input coordinates, got {tuple(pts.shape)}")
        labels = torch.ones(1, len(pts), 1, dtype=torch.long, device=m.device)
        with m.using(state.adapter) as sam, torch.no_grad():
            out = sam(image_embeddings=state.embedding.to(m.device, m.dtype), input_points=pts[None, :, None],
                      input_labels=labels, multimask_output=True)
        return out.pred_masks[0].float().cpu(), out.iou_scores[0].float().cpu()

    def predict(self, prompt: Prompt, *, multimask: bool = True, refine: bool = True) -> MaskPrediction:
        """Decode `prompt` against the current image's embedding.

        Args:
            prompt: points (x, y) / labels / box XYXY in original-image pixels, optional low-res mask logits.
            multimask: return SAM's 3 candidate masks (best for a single ambiguous click) instead of 1.
            refine: upscale the masks with this predictor's `refine` filter when it has one; False = SAM's
                bilinear upscale for this call (e.g. to compare the two).

        Raises:
            ModelError: no image set (call set_image first). PromptError: empty prompt, outside the image, bad shapes.
        """
        state = self._require()
        if not isinstance(prompt, Prompt):
            raise PromptError(f"predict needs a Prompt, got {type(prompt).__name__} (build one with Prompt(...))")
        prompt.validate(state.geo.orig_hw)
        m = self.model
        t0 = time.perf_counter()
        dev, dt = m.device, m.dtype
        kwargs: dict[str, torch.Tensor] = {}
        if prompt.n_points:
            pts = to_input_coords(prompt.points, state.geo)
            kwargs["input_points"] = torch.as_tensor(pts, dtype=dt, device=dev)[None, None]
            kwargs["input_labels"] = torch.as_tensor(prompt.labels, dtype=torch.long, device=dev)[None, None]
        if prompt.box is not None:
            kwargs["input_boxes"] = torch.as_tensor(to_input_boxes(prompt.box, state.geo), dtype=dt, device=dev)[None, None]
        if prompt.mask_input is not None:
            s = m.low_res_size
            if prompt.mask_input.shape != (s, s):
                raise PromptError(f"Prompt.mask_input has shape {prompt.mask_input.shape}, but {m.info.label} takes "
                                  f"low-res logits of shape ({s}, {s}): pass a previous MaskPrediction.low_res_logits[k]")
            kwargs["input_masks"] = torch.as_tensor(prompt.mask_input, dtype=dt, device=dev)[None, None]
        with m.using(state.adapter) as sam, torch.no_grad():
            out = sam(image_embeddings=state.embedding.to(dev, dt), multimask_output=multimask, **kwargs)
        low = out.pred_masks[0, 0].float().cpu()
        scores = out.iou_scores[0, 0].float().cpu()
        guide = state.guide if refine else None
        masks = frame_masks(low, state.geo, guide)
        ms = (time.perf_counter() - t0) * 1e3
        return MaskPrediction(
            masks=masks, scores=scores.numpy().astype(np.float32), low_res_logits=low.numpy(),
            timings={"embed_ms": state.embed_ms, "decode_ms": ms, "cache_hit": state.cache_hit},
            upscale="bilinear" if guide is None else "guided",
        )

"""Mask propagation with SAM 2's own video memory (transformers' `Sam2VideoModel`), with the same inputs, outputs and
stop rule as the model-agnostic `propagate`:

    video = memory_model(handle)                               # backend.models.sam2_video, from the same weights
    Sam2MemoryPropagator(video).propagate(frames, track, start=0)

Per direction, one memory session: every accepted mask of the carried objects is a conditioning frame (SAM 2's mask
prompt: the mask is the output there, and its memory is encoded), then each next frame is segmented from the
memory bank (the conditioning frames, the last 6 tracked frames and up to 16 object pointers), as Meta's
`SAM2VideoPredictor.propagate_in_video` does. Frames are preprocessed here (the image path's square resize and
normalisation, `prepare_image`), one at a time as they are reached; every object of a frame shares its image
features. The stop rule is `propagate`'s, with the previous frame's mask in place of the flow-carried one: the
predicted IoU of the kept mask (below `min_score`, or falling by more than `max_score_drop`), the area ratio and the
centroid shift against the previous frame; an object SAM 2 scores as absent is `lost`. `n_points`, `use_box`,
`use_mask_input` and `flow` do not apply (there is no re-prompting).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator, Mapping, Sequence

import numpy as np
import torch

from backend.data.frame import RGBDFrame
from backend.errors import ConfigError, ModelError
from backend.models.handle import LoadedModel
from backend.models.preprocess import geometry, prepare_image, upscale_logits
from backend.models.sam2_video import Sam2MemoryModel
from backend.sequences.propagate import (STEPS, FrameMask, PropagationConfig, Track, _judge, frames_ahead,
                                         start_objects)

__all__ = ["PROPAGATION_MODES", "propagation_mode", "Sam2MemoryPropagator", "propagate_memory"]

PROPAGATION_MODES = ("auto", "memory", "flow")
"""`memory`: SAM 2's own memory (this module); `flow`: the model-agnostic optical-flow propagator (`propagate`);
`auto`: memory for a SAM 2 model without a fine-tuned adapter, flow for every other model."""

_FEATURE_CACHE = 2  # image features kept per session: the frame being tracked and the one before


def propagation_mode(handle: LoadedModel, mode: str = "auto", *, adapter: str | None = None) -> str:
    """The propagator (`memory` or `flow`) for the loaded model `handle` predicting with `adapter` (None: the base
    model, no adapter), asked for with `mode` (one of `PROPAGATION_MODES`).

    Raises:
        ConfigError: `mode` is not one of `PROPAGATION_MODES`.
        ModelError: `memory` asked for a model that is not SAM 2, or one with a fine-tuned adapter active.
    """
    if mode not in PROPAGATION_MODES:
        raise ConfigError(f"unknown propagation mode {mode!r}: choose one of {PROPAGATION_MODES}")
    sam2 = handle.spec.family == "sam2"
    if mode == "memory" and not sam2:
        raise ModelError(f"propagation mode `memory` needs a SAM 2 model (sam2-hiera-*, sam2*_hiera_*.pt); "
                         f"{handle.info.label} is a {handle.spec.family} model: use mode `flow` or `auto`")
    if mode == "memory" and adapter is not None:
        raise ModelError(f"propagation mode `memory` runs SAM 2's memory, which the adapter {adapter!r} of "
                         f"{handle.info.label} was not trained with: use mode `flow` or `auto`")
    if mode == "auto":
        return "memory" if sam2 and adapter is None else "flow"
    return mode


class _LazyFrames(Mapping):
    """Frame position -> float[3, S, S] model input, preprocessed when first read (the session's `processed_frames`:
    its length is the clip's, which SAM 2 uses to bound the object pointers)."""

    def __init__(self, frames: Sequence[RGBDFrame], image_size: int) -> None:
        self.frames, self.size = frames, image_size
        self._last: tuple[int, torch.Tensor] | None = None

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self) -> Iterator[int]:
        return iter(range(len(self.frames)))

    def __getitem__(self, i: int) -> torch.Tensor:
        if self._last is None or self._last[0] != i:
            self._last = (i, prepare_image(self.frames[int(i)].rgb, self.size, square=True)[0])
        return self._last[1]


class Sam2MemoryPropagator:
    """Propagates a `Track`'s accepted masks through a sequence with SAM 2's memory (see the module docstring).

    Args:
        model: SAM 2's video model (`backend.models.sam2_video.memory_model`).

    Thread-safe: two propagations with one propagator (two studio tabs) take turns frame by frame (the model
    records each frame's predicted IoU on itself).
    """

    def __init__(self, model: Sam2MemoryModel) -> None:
        if not isinstance(model, Sam2MemoryModel):
            raise TypeError(f"Sam2MemoryPropagator needs a Sam2MemoryModel (backend.models.sam2_video.memory_model), "
                            f"got {type(model).__name__}")
        self.model = model
        self._lock = threading.Lock()

    @property
    def device(self) -> torch.device:
        return next(self.model.parameters()).device

    def _session(self, frames: Sequence[RGBDFrame]) -> object:
        from transformers.models.sam2_video.modeling_sam2_video import Sam2VideoInferenceSession

        h, w = frames[0].rgb.shape[:2]
        s = Sam2VideoInferenceSession(video_height=int(h), video_width=int(w), inference_device=self.device,
                                      dtype=torch.float32, max_vision_features_cache_size=_FEATURE_CACHE)
        s.processed_frames = _LazyFrames(frames, int(self.model.image_size))
        return s

    def _condition(self, session, obj_idx: int, frame: int, mask: np.ndarray) -> None:
        """A user's mask as a conditioning frame of object `obj_idx` (its output and its memory)."""
        size = int(self.model.image_size)
        m = torch.from_numpy(np.ascontiguousarray(mask, np.float32))[None, None].to(self.device)
        if m.shape[-2:] != (size, size):  # as Meta's add_new_mask: antialiased bilinear, then >= 0.5
            m = torch.nn.functional.interpolate(m, size=(size, size), mode="bilinear", align_corners=False,
                                                antialias=True)
            m = (m >= 0.5).float()
        out = self.model._run_single_frame_inference(
            inference_session=session, frame_idx=frame, obj_idx=obj_idx, batch_size=1, is_init_cond_frame=True,
            point_inputs=None, mask_inputs=m, reverse=False)
        session.store_output(obj_idx, frame, output_value=out, is_conditioning_frame=True)
        self.model._batch_encode_memories(session, frame, [obj_idx], [out["high_res_masks"]],
                                          [out["object_score_logits"]], [True])

    def _track_frame(self, session, frame: int, obj_idxs: list[int], reverse: bool) -> list[dict]:
        """Segment frame `frame` for the objects `obj_idxs` from their memory; their new memory is encoded."""
        outs = []
        for i in obj_idxs:
            out = self.model._run_single_frame_inference(
                inference_session=session, frame_idx=frame, obj_idx=i, batch_size=1, is_init_cond_frame=False,
                point_inputs=None, mask_inputs=None, reverse=reverse)
            session.store_output(i, frame, output_value=out, is_conditioning_frame=False)
            session.frames_tracked_per_obj[i][frame] = {"reverse": reverse}
            outs.append(out)
        self.model._batch_encode_memories(session, frame, obj_idxs, [o["high_res_masks"] for o in outs],
                                          [o["object_score_logits"] for o in outs], [False] * len(outs))
        return outs

    @torch.inference_mode()
    def _run(self, frames: Sequence[RGBDFrame], track: Track, start: int, step: int, objs: list[int],
             cfg: PropagationConfig, should_stop: Callable[[], bool] | None,
             on_frame: Callable[[int], None] | None) -> None:
        """Propagate `objs` from `start` in direction `step` (+1 / -1), as `propagate`'s `_run`."""
        session = self._session(frames)
        idx = {k: session.obj_id_to_idx(k) for k in objs}
        for k in objs:  # every accepted mask of the object is memory (behind the start, or the start itself)
            for f, fm in sorted(track.masks[k].items()):
                if fm.state == "accepted" and (f - start) * step <= 0:
                    with self._lock:
                        self._condition(session, idx[k], f, fm.mask)
        geo = geometry(frames[0].rgb.shape[:2], int(self.model.image_size), square=True)
        live = {k: track.get(k, start).mask for k in objs}
        last: dict[int, float | None] = {k: None for k in objs}
        for i, j in frames_ahead(track, start, step, live, cfg, should_stop):
            ks = list(live)
            with self._lock:
                outs = self._track_frame(session, j, [idx[k] for k in ks], reverse=step < 0)
            for k, out in zip(ks, outs):
                low = out["pred_masks"].reshape(-1, *out["pred_masks"].shape[-2:])[0]
                mask = (upscale_logits(low.float().cpu(), geo) > 0).numpy()
                score = float(out["iou_score"])
                why = _judge(mask, score, live[k], cfg, last[k])
                fm = FrameMask(mask, "flagged" if why else "propagated", score, why, i)
                track.masks.setdefault(k, {})[j] = fm
                if why:
                    del live[k]
                else:
                    live[k], last[k] = mask, score
            if on_frame is not None:
                on_frame(j)

    def propagate(self, frames: Sequence[RGBDFrame], track: Track, *, start: int,
                  objects: Sequence[int] | None = None, config: PropagationConfig = PropagationConfig(),
                  should_stop: Callable[[], bool] | None = None,
                  on_frame: Callable[[int], None] | None = None) -> Track:
        """Propagate the accepted masks at frame `start` through `frames`, in place in `track` (returned).

        Arguments, stopping and the states written are `backend.sequences.propagate.propagate`'s (see the module
        docstring for what the stop rule compares against). Frames of any size; masks come back at that size.
        """
        s, objs = start_objects(frames, track, start, objects)
        for step in STEPS[config.direction]:
            self._run(frames, track, s, step, objs, config, should_stop, on_frame)
        return track


def propagate_memory(model: Sam2MemoryModel, frames: Sequence[RGBDFrame], track: Track, *, start: int,
                     **kwargs) -> Track:
    """`Sam2MemoryPropagator(model).propagate(frames, track, start=start, **kwargs)`."""
    return Sam2MemoryPropagator(model).propagate(frames, track, start=start, **kwargs)

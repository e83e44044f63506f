"""Model-agnostic mask propagation through a sequence with any SAM-family predictor, and its stop rule.

    track = Track(n_frames=len(frames))
    track.accept(obj=1, frame=0, mask=first_mask)             # the user's mask (a click, a correction)
    propagate(predictor, frames, track, start=0)              # forward and backward from frame 0, every object
    track.flagged(1)                                          # frames where the stop rule stopped object 1
    track.accept(obj=1, frame=7, mask=corrected); propagate(predictor, frames, track, start=7)   # resume

Per step: carry the previous frame's mask along dense optical flow (with the depth gate, `carry.py`), prompt
the model with the carried mask's box, interior points and the mask as `mask_input`, keep the candidate that
agrees most with the carried mask, and flag the frame (and stop that object in that direction) when the
predicted IoU drops below `min_score`, or the mask jumps against the carried one: area ratio beyond
`max_area_ratio`, or centroid shift beyond `max_centroid_shift` of the image diagonal. Every object in a frame
shares one image embedding (one `set_image` per frame).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Iterator, Sequence

import numpy as np

from backend.config_json import JsonConfig, require, require_int, require_number
from backend.data.frame import RGBDFrame
from backend.errors import PromptError
from backend.models.predictor import SamPredictor
from backend.sequences.carry import FlowConfig, backward_flow, carry_mask, mask_prompt
from backend.training.metrics import iou

__all__ = ["PropagationConfig", "FrameMask", "Track", "propagate", "frames_ahead", "start_objects", "STEPS", "STATES"]

STATES = ("accepted", "propagated", "flagged")  # a frame's mask: given/promoted by the user, carried, stopped at
_DIRECTIONS = ("forward", "backward", "both")


@dataclass(frozen=True)
class PropagationConfig(JsonConfig):
    """How masks are carried, prompted and when propagation stops."""

    _nested = {"flow": FlowConfig}

    direction: str = "both"  # forward (increasing frame), backward, or both from the start frame
    n_points: int = 3  # positive interior points from the carried mask
    use_box: bool = True  # prompt with the carried mask's tight box
    use_mask_input: bool = True  # prompt with the carried mask as low-res logits
    min_score: float = 0.2  # flag when the model's predicted IoU falls below this (sam-tiny's run low)
    max_score_drop: float = 0.25  # flag when it falls by more than this from the previous carried frame
    max_area_ratio: float = 1.6  # flag when area(predicted) / area(carried) leaves [1/r, r]
    max_centroid_shift: float = 0.08  # flag when the centroid moves more than this share of the image diagonal
    max_frames: int | None = None  # stop after this many frames per direction (None: the sequence's end)
    flow: FlowConfig = field(default_factory=FlowConfig)  # optical flow and the depth gate

    def __post_init__(self) -> None:
        c = "PropagationConfig"
        require(self.direction in _DIRECTIONS, c, "direction", f"must be one of {_DIRECTIONS}, got {self.direction!r}")
        require_int(self.n_points, c, "n_points", lo=1, hi=16)
        for name in ("use_box", "use_mask_input"):
            v = getattr(self, name)
            require(isinstance(v, bool), c, name, f"must be true or false, got {v!r}")
        require_number(self.min_score, c, "min_score", lo=0.0, hi=1.0)
        require_number(self.max_score_drop, c, "max_score_drop", lo=1e-9, hi=1.0)
        require(isinstance(self.max_area_ratio, (int, float)) and 1.0 < self.max_area_ratio < math.inf, c,
                "max_area_ratio", f"must be a number > 1, got {self.max_area_ratio!r}")
        require_number(self.max_centroid_shift, c, "max_centroid_shift", lo=1e-9, hi=1.0)
        require_int(self.max_frames, c, "max_frames", lo=1, hi=10**7, none_ok=True)
        if isinstance(self.flow, dict):
            object.__setattr__(self, "flow", FlowConfig.from_dict(self.flow))
        require(isinstance(self.flow, FlowConfig), c, "flow", f"must be a FlowConfig or a dict, got "
                f"{type(self.flow).__name__}")


@dataclass(frozen=True, eq=False)
class FrameMask:
    """One object's mask in one frame of a sequence.

    Args:
        mask: bool[H, W] at the frame's resolution.
        state: `accepted` (the user's, or promoted), `propagated` (carried, passed the stop rule), `flagged`.
        score: the model's predicted IoU (1.0 for an accepted mask).
        reasons: why a flagged frame was flagged (`score 0.31 < 0.5`, `area x2.4`, `centroid moved 0.12`, `lost`).
        source: the frame it was carried from (None for an accepted mask).
    """

    mask: np.ndarray
    state: str
    score: float = 1.0
    reasons: tuple[str, ...] = ()
    source: int | None = None


class Track:
    """Every object's masks over the `n_frames` frames of one sequence (frame positions 0..n_frames-1)."""

    def __init__(self, n_frames: int) -> None:
        if n_frames < 1:
            raise ValueError(f"Track needs at least one frame, got n_frames={n_frames}")
        self.n_frames = int(n_frames)
        self.masks: dict[int, dict[int, FrameMask]] = {}

    def _check(self, frame: int) -> int:
        if not 0 <= int(frame) < self.n_frames:
            raise PromptError(f"frame {frame} is outside the sequence (0..{self.n_frames - 1})")
        return int(frame)

    def accept(self, obj: int, frame: int, mask: np.ndarray | None = None) -> None:
        """Mark object `obj`'s mask at `frame` as the user's: a new mask, or (mask None) promote the one there."""
        f = self._check(frame)
        if mask is None:
            have = self.masks.get(int(obj), {}).get(f)
            if have is None:
                raise PromptError(f"object {obj} has no mask at frame {f} to accept: segment it there first")
            mask = have.mask
        m = np.asarray(mask, bool)
        if not m.any():
            raise PromptError(f"the mask given for object {obj} at frame {f} is empty: segment the object first")
        self.masks.setdefault(int(obj), {})[f] = FrameMask(m.copy(), "accepted")

    def accept_frame(self, frame: int) -> list[int]:
        """Promote every object's mask at `frame` to accepted; returns the objects promoted."""
        f = self._check(frame)
        objs = [k for k, fm in self.masks.items() if f in fm and fm[f].state != "accepted"]
        for k in objs:
            self.accept(k, f)
        return objs

    def get(self, obj: int, frame: int) -> FrameMask | None:
        return self.masks.get(int(obj), {}).get(int(frame))

    def objects(self) -> list[int]:
        return sorted(self.masks)

    def states(self, obj: int) -> list[str]:
        """Per frame, the state of object `obj`'s mask ('' where it has none)."""
        fm = self.masks.get(int(obj), {})
        return [fm[i].state if i in fm else "" for i in range(self.n_frames)]

    def flagged(self, obj: int | None = None) -> list[int]:
        """Frames flagged for `obj` (or for any object), sorted."""
        objs = self.objects() if obj is None else [int(obj)]
        return sorted({f for k in objs for f, m in self.masks.get(k, {}).items() if m.state == "flagged"})

    def mask_stack(self, obj: int, shape: tuple[int, int]) -> list[np.ndarray]:
        """Per frame, object `obj`'s bool mask (empty where it has none)."""
        fm = self.masks.get(int(obj), {})
        return [fm[i].mask if i in fm else np.zeros(shape, bool) for i in range(self.n_frames)]


def _centroid(m: np.ndarray) -> np.ndarray:
    ys, xs = np.nonzero(m)
    return np.array([xs.mean(), ys.mean()])


def _judge(pred: np.ndarray, score: float, carried: np.ndarray, cfg: PropagationConfig,
           prev_score: float | None) -> tuple[str, ...]:
    """Why `pred` breaks the stop rule against the `carried` mask (empty tuple = it passes); `prev_score` is the
    predicted IoU of the frame it was carried from (None when that mask was the user's)."""
    if not pred.any():
        return ("lost",)
    why = []
    if score < cfg.min_score:
        why.append(f"score {score:.2f} < {cfg.min_score:.2f}")
    if prev_score is not None and prev_score - score > cfg.max_score_drop:
        why.append(f"score fell {prev_score:.2f} -> {score:.2f}")
    ratio = float(pred.sum()) / float(carried.sum())
    if not 1.0 / cfg.max_area_ratio <= ratio <= cfg.max_area_ratio:
        why.append(f"area x{ratio:.2f}")
    shift = float(np.linalg.norm(_centroid(pred) - _centroid(carried))) / math.hypot(*pred.shape)
    if shift > cfg.max_centroid_shift:
        why.append(f"centroid moved {shift:.3f}")
    return tuple(why)


def _step(predictor: SamPredictor, carried: np.ndarray, cfg: PropagationConfig, source: int,
          prev_score: float | None) -> FrameMask:
    """One object's mask in `frame` from its carried mask (the image is already set)."""
    if not carried.any():
        return FrameMask(carried, "flagged", 0.0, ("lost",), source)
    m = predictor.model
    prompt = mask_prompt(carried, n_points=cfg.n_points, image_size=m.image_size, low_res_size=m.low_res_size,
                         use_box=cfg.use_box, use_mask=cfg.use_mask_input, square=m.square_input)
    p = predictor.predict(prompt, multimask=True)
    agree = [iou(p.masks[i], carried) for i in range(p.k)]
    k = int(np.argmax(agree))
    mask, score = np.asarray(p.masks[k], bool), float(p.scores[k])
    why = _judge(mask, score, carried, cfg, prev_score)
    return FrameMask(mask, "flagged" if why else "propagated", score, why, source)


def frames_ahead(track: Track, start: int, step: int, live: dict[int, np.ndarray], cfg: PropagationConfig,
                 should_stop: Callable[[], bool] | None) -> Iterator[tuple[int, int]]:
    """(from, to) frame positions of a propagation from `start` in direction `step` (+1 / -1), one step at a time,
    while objects are `live` (the caller drops an object from it when its frame is flagged): ends at the sequence's
    end, after `cfg.max_frames` steps, when `should_stop()` says so, or when no object is left; an object that meets
    an accepted mask of it ahead is dropped from `live` here (its stretch is done)."""
    i, done = start, 0
    while live and 0 <= i + step < track.n_frames:
        if should_stop is not None and should_stop():
            return
        if cfg.max_frames is not None and done >= cfg.max_frames:
            return
        j = i + step
        for k in [k for k in live if (fm := track.get(k, j)) is not None and fm.state == "accepted"]:
            del live[k]  # the user's mask ahead: this object's stretch is done
        if not live:
            return
        yield i, j
        i, done = j, done + 1


def _run(predictor: SamPredictor, frames: Sequence[RGBDFrame], track: Track, start: int, step: int,
         objs: list[int], cfg: PropagationConfig, should_stop: Callable[[], bool] | None,
         on_frame: Callable[[int], None] | None) -> None:
    """Propagate `objs` from `start` in direction `step` (+1 / -1) until each is flagged, meets an accepted
    mask, or the sequence (or `max_frames`) ends."""
    live = {k: track.get(k, start).mask for k in objs}
    last: dict[int, float | None] = {k: None for k in objs}  # predicted IoU of the frame carried from
    prev = frames[start]
    for i, j in frames_ahead(track, start, step, live, cfg, should_stop):
        nxt = frames[j]
        flow = backward_flow(prev.rgb, nxt.rgb, cfg.flow)
        predictor.set_image(nxt)
        for k in list(live):
            carried = carry_mask(live[k], flow, prev_depth=prev.depth, next_depth=nxt.depth, config=cfg.flow)
            fm = _step(predictor, carried, cfg, i, last[k])
            track.masks.setdefault(k, {})[j] = fm
            if fm.state == "flagged":
                del live[k]
            else:
                live[k], last[k] = fm.mask, fm.score
        if on_frame is not None:
            on_frame(j)
        prev = nxt


def propagate(predictor: SamPredictor, frames: Sequence[RGBDFrame], track: Track, *, start: int,
              objects: Sequence[int] | None = None, config: PropagationConfig = PropagationConfig(),
              should_stop: Callable[[], bool] | None = None,
              on_frame: Callable[[int], None] | None = None) -> Track:
    """Propagate the accepted masks at frame `start` through `frames` (in place in `track`, which is returned).

    Args:
        predictor: any SAM-family predictor of the project (sam-tiny, an adapter, ViT-B/L/H).
        frames: the sequence, in order (a list, or anything indexable with len; frames are read lazily).
        track: holds the masks; the objects to carry need an accepted mask at `start` (`Track.accept`).
        start: frame position to start from.
        objects: object ids to carry (default: every object with an accepted mask at `start`).
        config: prompt, stop rule and direction.
        should_stop: polled between frames; True stops (the masks so far stay in `track`).
        on_frame: called with each frame position once its objects are done.

    Propagation of an object stops at its first flagged frame (the user corrects it there, accepts, and calls
    again from that frame), at a frame holding an accepted mask of it, or at the sequence's end. Frames beyond
    a stop keep what they held.
    """
    s, objs = start_objects(frames, track, start, objects)
    for step in STEPS[config.direction]:
        _run(predictor, frames, track, s, step, objs, config, should_stop, on_frame)
    return track


STEPS = {"forward": (1,), "backward": (-1,), "both": (1, -1)}
"""The directions a propagation takes, in order, for each `PropagationConfig.direction`."""


def start_objects(frames: Sequence[RGBDFrame], track: Track, start: int,
                  objects: Sequence[int] | None) -> tuple[int, list[int]]:
    """The checked start position and the objects to carry from it: `objects` (default every object) that have an
    accepted mask there.

    Raises:
        ValueError: `frames` and `track` differ in length, or `start` is outside the track.
        PromptError: no such object has an accepted mask at `start`.
    """
    if len(frames) != track.n_frames:
        raise ValueError(f"propagate: {len(frames)} frames but the track has {track.n_frames}")
    s = track._check(start)
    objs = [int(k) for k in (objects if objects is not None else track.objects())
            if (fm := track.get(k, s)) is not None and fm.state == "accepted"]
    if not objs:
        raise PromptError(f"no object has an accepted mask at frame {s}: segment and accept one there first")
    return s, objs

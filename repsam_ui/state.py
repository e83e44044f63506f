"""Per-client state of one studio tab, the coalescing task runner its callbacks submit to, and an event log.

Nothing here touches viser: panels read and write a `ClientState`; `LatestRunner` keeps callbacks non-blocking
(they submit and return) while never running two loads or two segmentations of one tab at once; `EventLog`
records what happened (with timings) so tests and the benchmark can wait on events instead of sleeping.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from repsam_ui.prompts import PromptSet

__all__ = ["Cloud", "ModelResult", "ClientState", "LatestRunner", "EventLog", "Event"]


@dataclass
class Cloud:
    """The current frame's point cloud: full resolution (for picking) and the subset that is displayed.

    Args:
        points: float32[N, 3] OpenCV camera frame, metres; colors: uint8[N, 3]; pixels: int32[N, 2] (x, y).
        display: int64[M] indices of the points sent to the browser (M <= max display points).
    """

    points: np.ndarray
    colors: np.ndarray
    pixels: np.ndarray
    display: np.ndarray

    @property
    def n(self) -> int:
        return int(self.points.shape[0])


@dataclass
class ModelResult:
    """One model's answer to the current prompt (the chosen one of its candidate masks) and its scores."""

    name: str
    label: str
    mask: np.ndarray  # bool[H, W]
    score: float  # the model's predicted IoU of `mask`
    metrics: dict[str, Any] | None  # iou, boundary_f1, instance_id from Engine.segment(score=True) (None: no labels)
    timings: dict[str, Any]  # embed_ms, decode_ms, cache_hit
    total_ms: float  # wall time of this model inside engine.segment, as seen by the studio
    upscale: str = "bilinear"  # how the mask came from the logits: "guided" (edge-aware filter) or "bilinear"
    logits: np.ndarray | None = None  # float32[h, w] low-res logits of `mask`: the next corrective click's mask_input
    candidate: int = 0  # index of `mask` among the model's candidates
    candidates: int = 1  # how many candidates the model returned (3 after a single click)


@dataclass
class ClientState:
    """What one browser tab is looking at. Only that tab's callbacks change it (under `lock`)."""

    client_id: int
    dataset: str | None = None  # the dataset path as given to the engine (data-root relative when possible)
    n_frames: int = 0
    frame_index: int = 0
    frame: Any = None  # backend RGBDFrame
    cloud: Cloud | None = None
    prompt: PromptSet | None = None
    results: dict[str, ModelResult] = field(default_factory=dict)
    predictions: dict[str, Any] = field(default_factory=dict)  # model -> MaskPrediction the results came from
    candidate_rank: int = 0  # which of SAM's candidates is shown: 0 = best-scored, 1 = second, 2 = third
    results_for: int = -1  # prompt generation the results answer
    prompt_gen: int = 0  # bumped on every prompt edit
    frame_gen: int = 0  # bumped on every frame switch
    color_mode: str = "RGB"
    mask_model: str | None = None  # the model whose mask the scene image and "Model mask" colouring show
    click_positive: bool = True  # a plain click adds a positive point (the Scene tab's "Click adds")
    refine: bool = True  # edge-aware mask upscale (the Compare tab's "Edge-aware masks")
    in_viewport: bool = True  # the masks also as large panels in the 3-D view ("Compare in viewport")
    diff_pair: tuple[str, str] | None = None  # two models whose difference is shown as a panel, or None
    selected_models: list[str] = field(default_factory=list)
    session: Any = None  # backend AnnotationSession
    everything: list[dict[str, Any]] = field(default_factory=list)  # "segment everything" masks of this frame
    everything_model: str | None = None  # the model that found them
    lock: threading.RLock = field(default_factory=threading.RLock, repr=False)

    def reset_prompt(self) -> None:
        """Fresh prompt for the current frame; drops old results."""
        with self.lock:
            if self.frame is not None:
                h, w = self.frame.rgb.shape[:2]
                self.prompt = PromptSet(w, h)
            else:
                self.prompt = None
            self.results = {}
            self.predictions = {}
            self.candidate_rank = 0
            self.results_for = -1
            self.prompt_gen += 1


class LatestRunner:
    """Runs submitted callables on an executor one at a time; while one runs, only the newest waiting one is kept.

    `submit` never blocks. Exceptions go to `on_error(exc)`.
    """

    def __init__(self, executor: Executor, *, on_error: Callable[[BaseException], None]) -> None:
        self._executor = executor
        self._on_error = on_error
        self._lock = threading.Lock()
        self._running = False
        self._pending: Callable[[], None] | None = None
        self._idle = threading.Event()
        self._idle.set()

    def submit(self, fn: Callable[[], None]) -> None:
        with self._lock:
            self._idle.clear()
            if self._running:
                self._pending = fn
                return
            self._running = True
        self._executor.submit(self._loop, fn)

    def _loop(self, fn: Callable[[], None]) -> None:
        while fn is not None:
            try:
                fn()
            except BaseException as e:  # noqa: BLE001 - reported to the user by on_error
                try:
                    self._on_error(e)
                except Exception:  # noqa: BLE001
                    pass
            with self._lock:
                fn, self._pending = self._pending, None
                if fn is None:
                    self._running = False
                    self._idle.set()

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Block until nothing runs or waits (for tests and shutdown)."""
        return self._idle.wait(timeout)


@dataclass(frozen=True)
class Event:
    seq: int
    client_id: int | None
    name: str
    time: float
    data: dict[str, Any]


class EventLog:
    """Append-only log of studio events ("cloud_sent", "masks", "job_done", ...), waitable from any thread."""

    def __init__(self, *, keep: int = 2000) -> None:
        self._events: list[Event] = []
        self._cond = threading.Condition()
        self._seq = 0
        self._keep = keep

    def record(self, client_id: int | None, name: str, /, **data: Any) -> Event:
        with self._cond:
            self._seq += 1
            ev = Event(self._seq, client_id, name, time.time(), data)
            self._events.append(ev)
            del self._events[: max(0, len(self._events) - self._keep)]
            self._cond.notify_all()
            return ev

    @property
    def last_seq(self) -> int:
        with self._cond:
            return self._seq

    def events(self, name: str | None = None, *, client_id: int | None = None, after: int = 0) -> list[Event]:
        with self._cond:
            return [e for e in self._events if e.seq > after and (name is None or e.name == name)
                    and (client_id is None or e.client_id == client_id)]

    def wait(self, name: str, *, client_id: int | None = None, after: int = 0, timeout: float = 30.0,
             where: Callable[[Event], bool] | None = None) -> Event:
        """The first event `name` after seq `after` (matching `where`); TimeoutError naming what was awaited."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for e in self._events:
                    if e.seq > after and e.name == name and (client_id is None or e.client_id == client_id) \
                            and (where is None or where(e)):
                        return e
                left = deadline - time.monotonic()
                if left <= 0:
                    seen = [(e.name, e.data) for e in self._events if e.seq > after][-8:]
                    raise TimeoutError(f"no {name!r} event for client {client_id} within {timeout:.0f} s; "
                                       f"last events: {seen}")
                self._cond.wait(left)

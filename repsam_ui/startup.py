"""The studio's warm start: what a newcomer's first click needs is done while the page loads.

`python app.py` prints its URL before torch is even imported (the facade imports no torch); `WarmStart` then, on
a thread of its own:
1. reads the model catalogue (this imports torch and transformers; the catalogue is cached for the tabs);
2. loads the models a new tab compares (`default_models`: sam-tiny zero-shot, + LoRA, + RepSAM), adapters merged,
   (the other offered models load later, once no tab has clicked for `quiet_s`);
3. embeds the frame a new tab opens (`default_dataset`, frame 0) for those models: the engine's embedding cache
   (memory and `<workspace>/cache/embeddings`), the very keys the tab's click asks for;
4. runs one decode per model on that frame (a point on its largest object) and scores it, so the first click
   pays no first-call costs (lazy kernels, the guided filter, the metrics' imports).
A click that comes before a step has finished waits for that step's running work instead of repeating it.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence

import numpy as np

from backend.api import Prompt
from repsam_ui.compare_panel import DEFAULT_KINDS

__all__ = ["default_dataset", "default_models", "object_pixel", "WarmStart"]

log = logging.getLogger("repsam_ui")


def default_dataset(names: Sequence[str]) -> str | None:
    """The dataset a new tab opens (the Scene tab's rule): the first found that is not the natural source domain
    (it has no depth to show), else the first one; None when there is none."""
    return next((n for n in names if not n.rstrip("/").endswith("natural")), names[0] if names else None)


def default_models(entries: Sequence) -> list[str]:
    """The models a new tab compares (the Compare tab's rule): the catalogue's zero-shot, LoRA and RepSAM entries
    among its first six, else its first entry. `entries`: `ModelEntry` items in catalogue order."""
    names = [m.name for i, m in enumerate(entries) if m.kind in DEFAULT_KINDS and i < 6]
    return names or [m.name for m in entries[:1]]


def object_pixel(frame) -> tuple[float, float]:
    """(x, y) pixel at the middle of the frame's largest labelled object (the frame's centre when unlabelled)."""
    inst = frame.instances
    h, w = inst.shape
    ids, counts = np.unique(inst[inst > 0], return_counts=True)
    if len(ids) == 0:
        return (w - 1) / 2, (h - 1) / 2
    ys, xs = np.nonzero(inst == ids[np.argmax(counts)])
    k = int(np.argmin((xs - xs.mean()) ** 2 + (ys - ys.mean()) ** 2))  # an object pixel nearest its centroid
    return float(xs[k]), float(ys[k])


class WarmStart:
    """Loads, embeds and decodes the studio's default view in the background (`start()` returns at once).

    `steps` holds {step: seconds} as they finish ("catalogue", "models", "embeddings", "decode"); `ready` is set
    once the default view is warm (after "decode", or when a step failed: `error`), `done` when everything has
    run. Nothing here is needed for correctness: a click before `ready` does the remaining work itself.
    """

    def __init__(self, studio, *, quiet_s: float = 20.0) -> None:
        self.studio = studio
        self.quiet_s = quiet_s  # the models no tab compares at first load after this long without a click
        self.engine = studio.engine
        self.steps: dict[str, float] = {}
        self.dataset: str | None = None
        self.models: list[str] = []
        self.error: BaseException | None = None
        self.ready = threading.Event()
        self.done = threading.Event()
        self._thread = threading.Thread(target=self._run, name="studio-warm-start", daemon=True)

    def start(self) -> "WarmStart":
        self._thread.start()
        return self

    def wait(self, timeout: float | None = None) -> bool:
        return self.done.wait(timeout)

    def _step(self, name: str, t0: float) -> float:
        now = time.perf_counter()
        self.steps[name] = now - t0
        return now

    def _run(self) -> None:
        try:
            self._warm()
        except Exception as e:  # noqa: BLE001 - only a head start: the tab's own click reports real errors
            self.error = e
            log.warning("warm start stopped: %s", e)
        finally:
            self.ready.set()
            self.done.set()
            if self.error is not None:
                log.warning("warm start failed after %s", ", ".join(f"{k} {v:.1f} s" for k, v in self.steps.items()))

    def _warm(self) -> None:
        t = time.perf_counter()
        entries = self.studio.models()  # the catalogue (imports torch), cached for every tab
        self.models = default_models(entries)
        names = [d.name for d in self.studio.datasets()]
        self.dataset = default_dataset(names)
        t = self._step("catalogue", t)
        eng = self.engine
        eng.warm_up(self.models).result()
        t = self._step("models", t)
        if self.dataset is None:
            return
        frame = eng.frame(self.dataset, 0)
        job = eng.prefetch(frame, self.models)
        if not job.wait(600):  # an engine closed meanwhile never finishes it
            return
        if job.errors:
            raise next(iter(job.errors.values()))
        t = self._step("embeddings", t)
        x, y = object_pixel(frame)
        preds = eng.segment(frame, Prompt(points=[[x, y]], labels=[1]), models=self.models, multimask=True)
        for p in preds.values():
            eng.score_mask(frame, np.asarray(p.masks[0], bool))
        self._step("decode", t)
        self.ready.set()
        log.info("warm start: the default view is ready (%s)", ", ".join(f"{k} {v:.1f} s" for k, v in self.steps.items()))
        self._when_quiet(self.quiet_s)
        eng.warm_up()  # the other offered models (shipped RepSAM-RGB, ...), not while someone is clicking

    def _when_quiet(self, seconds: float) -> None:
        """Return once no tab has edited a prompt or shown masks for `seconds` (checked every second)."""
        ev = self.studio.events
        last, seq = time.monotonic(), ev.last_seq
        while time.monotonic() - last < seconds:
            time.sleep(min(1.0, seconds))
            if ev.events("prompt", after=seq) or ev.events("masks", after=seq):
                last, seq = time.monotonic(), ev.last_seq

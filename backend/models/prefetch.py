"""Background embedding work the engine hands out: `Prefetch` (one frame, some models; cancellable, with a
callback when all are ready) and `weights_identity` (a content hash of a run folder's weights, the adapter's id
in the on-disk embedding cache)."""

from __future__ import annotations

import hashlib
import logging
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from pathlib import Path

__all__ = ["Prefetch", "weights_identity"]

log = logging.getLogger("repsam.engine")


def weights_identity(run_dir: Path) -> str:
    """A content hash of a run folder's weight files (adapter, depth head) and config: the adapter's identity in
    the on-disk embedding cache, the same in every process."""
    h = hashlib.blake2b(digest_size=8)
    files = sorted(p for p in Path(run_dir).rglob("*") if p.is_file() and (
        p.suffix in (".safetensors", ".bin", ".pt") or p.name in ("config.json", "adapter_config.json")))
    for p in files:
        h.update(str(p.relative_to(run_dir)).encode())
        with open(p, "rb") as fh:
            for chunk in iter(lambda fh=fh: fh.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()



class Prefetch:
    """Background embedding of one frame for some models (`Engine.prefetch`); cancel it when the frame is left.

    `done` holds {model: ms it took (0.0 when it was cached)} of the finished ones; callbacks added with
    `on_ready` run (on the engine's thread) once every model's embedding is ready, never after `cancel()`.
    """

    def __init__(self, models: Sequence[str]) -> None:
        self.models = tuple(models)
        self.done: dict[str, float] = {}
        self.errors: dict[str, BaseException] = {}
        self.started = time.perf_counter()
        self.finished: float | None = None
        self._futures: list[Future] = []
        self._callbacks: list[Callable[["Prefetch"], None]] = []
        self._lock = threading.Lock()
        self._cancelled = False
        self._all = threading.Event()

    @property
    def cancelled(self) -> bool:
        return self._cancelled

    @property
    def ready(self) -> bool:
        """Every model's embedding is in the cache (or failed: see `errors`)."""
        return self._all.is_set()

    @property
    def ready_ms(self) -> float | None:
        """From `Engine.prefetch` to every embedding ready, ms (None until then)."""
        return None if self.finished is None else (self.finished - self.started) * 1e3

    def wait(self, timeout: float | None = None) -> bool:
        return self._all.wait(timeout)

    def cancel(self) -> None:
        """Drop the work not started yet (a running embedding finishes and stays cached)."""
        with self._lock:
            self._cancelled = True
            self._callbacks.clear()
        for f in self._futures:
            f.cancel()

    def on_ready(self, fn: Callable[["Prefetch"], None]) -> None:
        with self._lock:
            if not self._all.is_set():
                self._callbacks.append(fn)
                return
            if self._cancelled:
                return
        fn(self)

    def _finish(self, name: str, ms: float | None, error: BaseException | None) -> None:
        with self._lock:
            if error is not None:
                self.errors[name] = error
            else:
                self.done[name] = float(ms or 0.0)
            if len(self.done) + len(self.errors) < len(self.models) or self._all.is_set():
                return
            self.finished = time.perf_counter()
            self._all.set()
            callbacks = [] if self._cancelled else list(self._callbacks)
            self._callbacks.clear()
        for fn in callbacks:
            try:
                fn(self)
            except Exception:  # noqa: BLE001 - a listener's error must not stop the engine's thread
                log.exception("prefetch callback failed")

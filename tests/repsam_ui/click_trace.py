"""Follows one click through a real studio with a profiler on every thread it crosses (`threading.setprofile`,
installed before the studio starts, so viser's and the studio's pool threads carry it).

What it records while `recording` is set:
- `chain`: the project functions (repsam_ui/ and backend/) from the click handler to the viewport panels'
  update: the stack of the thread that submitted the segmentation (at `LatestRunner.submit`), then the stack of
  the runner thread at `CompareView.show`; a function is one hop.
- `calls`: how often some functions ran (`colors.overlay_mask`, `Engine.score_mask`, `Engine.segment`).
Used by tests/repsam_ui/test_click_path.py and bench/bench_click_path.py; works on any version of the studio that
has `LatestRunner.submit` and `CompareView.show`.
"""

from __future__ import annotations

import sys
import threading
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PROJECT = (str(ROOT / "repsam_ui") + "/", str(ROOT / "backend") + "/")
CARRIERS = ("ThreadPoolExecutor-", "studio")  # viser's callback pool and the studio's pool


def _name(code) -> str:
    rel = Path(code.co_filename).relative_to(ROOT).with_suffix("")
    return f"{'.'.join(rel.parts)}.{code.co_qualname}"


class ClickTrace:
    """Install with `start()` before the studio is built; `recording` on around one click; `stop()` at the end."""

    def __init__(self, *, counted: tuple[str, ...] = ("overlay_mask", "score_mask", "segment")) -> None:
        from repsam_ui.compare_view import CompareView
        from repsam_ui.state import LatestRunner

        self.recording = False
        self._submit = LatestRunner.submit.__code__
        self._show = CompareView.show.__code__
        self._counted = set(counted)
        self.submit_stacks: list[list[str]] = []
        self.show_stacks: list[list[str]] = []
        self.calls: Counter[str] = Counter()
        self._lock = threading.Lock()

    def _stack(self, frame) -> list[str]:
        out = []
        while frame is not None:
            if frame.f_code.co_filename.startswith(PROJECT):
                out.append(_name(frame.f_code))
            frame = frame.f_back
        return out[::-1]  # outermost first

    def _profile(self, frame, event, arg) -> None:
        if not threading.current_thread().name.startswith(CARRIERS):
            sys.setprofile(None)  # e.g. the engine's embedding thread: it carries no click, so it runs unprofiled
            return
        if not self.recording or event != "call":
            return
        code = frame.f_code
        if code is self._submit or code is self._show:
            stack = self._stack(frame)
            with self._lock:
                (self.submit_stacks if code is self._submit else self.show_stacks).append(stack)
        elif code.co_name in self._counted and code.co_filename.startswith(PROJECT):
            with self._lock:
                self.calls[_name(code)] += 1

    def start(self) -> None:
        threading.setprofile(self._profile)

    def stop(self) -> None:
        threading.setprofile(None)
        sys.setprofile(None)

    def reset(self) -> None:
        with self._lock:
            self.submit_stacks, self.show_stacks, self.calls = [], [], Counter()

    @property
    def chain(self) -> list[str]:
        """Click handler -> ... -> `LatestRunner.submit`, then the runner's `_loop` -> ... -> `CompareView.show`
        (the first submission of the click and the first panel update after it)."""
        if not self.submit_stacks or not self.show_stacks:
            return []
        return self.submit_stacks[0] + self.show_stacks[-1]

    def count(self, suffix: str) -> int:
        """Calls recorded of the functions whose qualified name ends with `suffix`."""
        return sum(n for name, n in self.calls.items() if name.endswith(suffix))

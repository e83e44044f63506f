"""The prompt a person is building on one frame: positive/negative points and a box, with undo.

Pure state (no viser): the scene panel adds clicks, the compare panel turns it into the engine's `Prompt`.
Coordinates are pixels (x, y) of the frame's image; boxes are XYXY.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["PromptSet", "engine_prompt_class"]


def engine_prompt_class():
    """The engine's `Prompt` type (from the facade, `backend.api`)."""
    from backend.api import Prompt

    return Prompt


@dataclass
class PromptSet:
    """Points and an optional box, edited by clicks; every edit can be undone.

    Args:
        width, height: the image the prompt is for (clicks are clamped to it).
    """

    width: int
    height: int
    points: list[tuple[float, float]] = field(default_factory=list)
    labels: list[int] = field(default_factory=list)
    box: tuple[float, float, float, float] | None = None
    _history: list[tuple[list, list, tuple | None]] = field(default_factory=list, repr=False)

    def _push(self) -> None:
        self._history.append((list(self.points), list(self.labels), self.box))

    def add_point(self, x: float, y: float, *, positive: bool = True) -> None:
        """Add a click at pixel (x, y) (clamped into the image)."""
        self._push()
        x = float(min(max(x, 0.0), self.width - 1))
        y = float(min(max(y, 0.0), self.height - 1))
        self.points.append((x, y))
        self.labels.append(1 if positive else 0)

    def set_box(self, box: tuple[float, float, float, float] | None) -> None:
        """Set (or with None remove) the XYXY box, clipped to the image."""
        self._push()
        if box is None:
            self.box = None
            return
        x1, y1, x2, y2 = box
        x1, x2 = sorted((min(max(x1, 0.0), self.width), min(max(x2, 0.0), self.width)))
        y1, y2 = sorted((min(max(y1, 0.0), self.height), min(max(y2, 0.0), self.height)))
        self.box = (float(x1), float(y1), float(x2), float(y2))

    def undo(self) -> bool:
        """Revert the last edit; False when there was nothing to undo."""
        if not self._history:
            return False
        self.points, self.labels, self.box = self._history.pop()
        return True

    def clear(self) -> None:
        """Remove every point and the box (undoable)."""
        if self.is_empty:
            return
        self._push()
        self.points, self.labels, self.box = [], [], None

    @property
    def is_empty(self) -> bool:
        return not self.points and self.box is None

    @property
    def n_positive(self) -> int:
        return sum(1 for v in self.labels if v == 1)

    @property
    def n_negative(self) -> int:
        return sum(1 for v in self.labels if v == 0)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """points float64[N, 2] (x, y), labels int64[N], box float64[4] | None."""
        pts = np.asarray(self.points, np.float64).reshape(-1, 2)
        lab = np.asarray(self.labels, np.int64).reshape(-1)
        box = None if self.box is None else np.asarray(self.box, np.float64)
        return pts, lab, box

    def to_prompt(self):
        """The engine's `Prompt` for the current points and box."""
        pts, lab, box = self.arrays()
        return engine_prompt_class()(points=pts, labels=lab, box=box)

    def describe(self) -> str:
        """One line for the UI: '2 positive, 1 negative, box'."""
        parts = [f"{self.n_positive} positive", f"{self.n_negative} negative"]
        if self.box is not None:
            parts.append("box")
        return ", ".join(parts)

    def to_dict(self) -> dict:
        return {"points": [list(p) for p in self.points], "labels": list(self.labels),
                "box": None if self.box is None else list(self.box)}

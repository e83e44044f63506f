"""The `Prompt` given to a SAM predictor: positive/negative points, a box, and a previous low-res mask.

Coordinates are pixels (x, y) of the ORIGINAL image with (0, 0) the centre of the top-left pixel, so a point on
the image lies in [-0.5, W - 0.5] x [-0.5, H - 0.5]; box corners may also touch the outer border (up to W, H).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import ndimage

from backend.errors import PromptError

__all__ = ["Prompt", "farthest_interior_point"]


def farthest_interior_point(mask: np.ndarray) -> np.ndarray:
    """Where a deterministic point prompt goes: the pixel (x, y) of a bool[H, W] mask farthest from its boundary
    (distance-transform argmax, the image border counting as boundary; ties: the first in row-major order).

    Returns float64[2] (x, y) pixels; (0, 0) for an empty mask (callers check emptiness first).

    The transform runs on the mask's bounding box padded by one False pixel: for a pixel inside, the padding pixel
    straight across is at least as near as anything beyond it, so the distances (and the row-major tie order) are
    those of the full frame.
    """
    m = np.asarray(mask, bool)
    rows = np.flatnonzero(m.any(axis=1))
    if rows.size == 0:
        return np.zeros(2, np.float64)
    cols = np.flatnonzero(m.any(axis=0))
    r0, c0 = int(rows[0]), int(cols[0])
    dt = ndimage.distance_transform_edt(np.pad(m[r0:int(rows[-1]) + 1, c0:int(cols[-1]) + 1], 1))[1:-1, 1:-1]
    y, x = np.unravel_index(int(np.argmax(dt)), dt.shape)
    return np.array([x + c0, y + r0], np.float64)


def _as_array(value: Any, dtype: type, what: str) -> np.ndarray:
    try:
        return np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as e:
        raise PromptError(f"Prompt.{what} is not numeric ({e}); give numbers in pixels") from e


@dataclass(frozen=True, eq=False)
class Prompt:
    """What to segment in one image.

    Args:
        points: float64[N, 2] click positions (x, y) in original-image pixels; N may be 0.
        labels: int64[N], 1 = positive (object), 0 = negative (not object), one per point.
        box: float64[4] XYXY box (x1, y1, x2, y2) in original-image pixels, x1 <= x2 and y1 <= y2, or None.
        mask_input: float32[h, w] low-res mask LOGITS from a previous prediction (`MaskPrediction.low_res_logits[k]`)
            for iterative refinement, or None. Its size (4x the embedding grid, e.g. 256 for real SAM) is checked by
            the predictor, which knows the model.
    """

    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    labels: np.ndarray = field(default_factory=lambda: np.zeros((0,), dtype=np.int64))
    box: np.ndarray | None = None
    mask_input: np.ndarray | None = None

    def __post_init__(self) -> None:
        pts = _as_array(self.points, np.float64, "points")
        if pts.size == 0:
            pts = np.zeros((0, 2))
        if pts.ndim == 1 and pts.shape[0] == 2:
            pts = pts[None]
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise PromptError(f"Prompt.points must have shape [N, 2] (x, y per point), got {pts.shape}")
        labels = _as_array(self.labels, np.float64, "labels").reshape(-1)
        if labels.shape[0] != pts.shape[0]:
            raise PromptError(
                f"Prompt has {pts.shape[0]} points but {labels.shape[0]} labels: give one label (1 positive, "
                "0 negative) per point"
            )
        if not np.all(np.isin(labels, (0, 1))):
            raise PromptError(f"Prompt.labels must be 1 (positive) or 0 (negative), got {sorted(set(labels.tolist()))}")
        if not np.all(np.isfinite(pts)):
            raise PromptError("Prompt.points contain NaN or infinite coordinates")
        box = self.box
        if box is not None:
            box = _as_array(box, np.float64, "box").reshape(-1)
            if box.shape != (4,):
                raise PromptError(f"Prompt.box must be 4 numbers XYXY (x1, y1, x2, y2), got {box.size} values")
            if not np.all(np.isfinite(box)):
                raise PromptError("Prompt.box contains NaN or infinite coordinates")
            if box[2] < box[0] or box[3] < box[1]:
                raise PromptError(
                    f"Prompt.box {box.tolist()} is not XYXY: need x1 <= x2 and y1 <= y2 (top-left corner first)"
                )
        mask = self.mask_input
        if mask is not None:
            mask = _as_array(mask, np.float32, "mask_input")
            while mask.ndim > 2 and mask.shape[0] == 1:
                mask = mask[0]
            if mask.ndim != 2:
                raise PromptError(
                    f"Prompt.mask_input must be one low-res logit map [h, w] (a previous low_res_logits[k]), "
                    f"got shape {mask.shape}"
                )
            if not np.all(np.isfinite(mask)):
                raise PromptError("Prompt.mask_input contains NaN or infinite logits")
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "labels", labels.astype(np.int64))
        object.__setattr__(self, "box", box)
        object.__setattr__(self, "mask_input", mask)

    @classmethod
    def point(cls, x: float, y: float, *, positive: bool = True) -> "Prompt":
        """A single click at (x, y) pixels."""
        return cls(points=[[x, y]], labels=[1 if positive else 0])

    @classmethod
    def from_box(cls, box: Any) -> "Prompt":
        """A box-only prompt, XYXY pixels."""
        return cls(box=box)

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])

    @property
    def is_empty(self) -> bool:
        """True when there is neither a point nor a box (a mask alone cannot start a segmentation)."""
        return self.n_points == 0 and self.box is None

    def with_points(self, points: Any, labels: Any) -> "Prompt":
        """A copy with more points appended (e.g. a corrective click), keeping box and mask_input."""
        pts = _as_array(points, np.float64, "points").reshape(-1, 2)
        lab = _as_array(labels, np.float64, "labels").reshape(-1)
        return Prompt(np.concatenate([self.points, pts]), np.concatenate([self.labels, lab]), self.box, self.mask_input)

    def with_mask(self, mask_input: np.ndarray | None) -> "Prompt":
        """A copy whose mask_input is `mask_input` (low-res logits [h, w] of a previous prediction)."""
        return Prompt(self.points, self.labels, self.box, mask_input)

    def validate(self, image_hw: tuple[int, int]) -> "Prompt":
        """Check the prompt against an image of (height, width) pixels; returns self or raises `PromptError`."""
        h, w = int(image_hw[0]), int(image_hw[1])
        if self.is_empty:
            raise PromptError(
                "the prompt is empty: add at least one point (positive or negative) or a box"
                + (" (a mask_input alone only refines a previous prompt)" if self.mask_input is not None else "")
            )
        if self.n_points:
            x, y = self.points[:, 0], self.points[:, 1]
            bad = (x < -0.5) | (x > w - 0.5) | (y < -0.5) | (y > h - 0.5)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise PromptError(
                    f"prompt point {i} at (x={x[i]:g}, y={y[i]:g}) is outside the {w}x{h} image; points are (x, y) "
                    f"pixels with 0 <= x <= {w - 1} and 0 <= y <= {h - 1}"
                )
        if self.box is not None:
            x1, y1, x2, y2 = self.box
            if x1 < -0.5 or y1 < -0.5 or x2 > w or y2 > h:
                raise PromptError(
                    f"prompt box {self.box.tolist()} extends outside the {w}x{h} image; boxes are XYXY pixels within "
                    f"0..{w} x 0..{h}"
                )
            if x2 < 0 or y2 < 0 or x1 > w - 0.5 or y1 > h - 0.5:
                raise PromptError(f"prompt box {self.box.tolist()} does not overlap the {w}x{h} image")
        return self

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (lists of numbers)."""
        return {
            "points": self.points.tolist(),
            "labels": self.labels.tolist(),
            "box": None if self.box is None else self.box.tolist(),
            "mask_input": None if self.mask_input is None else self.mask_input.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Prompt":
        """Inverse of `to_dict`."""
        unknown = set(d) - {"points", "labels", "box", "mask_input"}
        if unknown:
            raise PromptError(f"unknown prompt fields {sorted(unknown)}; expected points, labels, box, mask_input")
        return cls(d.get("points", []), d.get("labels", []), d.get("box"), d.get("mask_input"))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Prompt):
            return NotImplemented
        same = lambda a, b: (a is None and b is None) or (a is not None and b is not None and a.shape == b.shape
                                                         and bool(np.array_equal(a, b)))
        return same(self.points, other.points) and same(self.labels, other.labels) and same(self.box, other.box) \
            and same(self.mask_input, other.mask_input)

    __hash__ = None  # type: ignore[assignment]

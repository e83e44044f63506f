"""What to read from a recording: topics, pairing tolerance, depth units, time window, subsampling."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

__all__ = ["RecordingConfig"]


@dataclass(frozen=True)
class RecordingConfig:
    """Options of `RecordingDataset` (all optional: the defaults read a typical recording as it is).

    Args:
        colour_topic: colour image topic; None = the only colour stream (an error lists them when several).
        depth_topic: depth image topic; None = the only depth stream (an aligned one is preferred).
        tolerance_ms: colour and depth pair only when their bag times are at most this far apart.
        depth_scale: metres per unit of integer depth; None = the recording's `Depth Units` or 0.001 (mm).
        start_s, end_s: time window in seconds from the first colour or depth message; None = unbounded.
        every: keep every N-th pair (after the window).
        rate_hz: keep at most this many pairs per second (after `every`); None = all.
        register: reproject depth into the colour camera; None = only when the depth is not already aligned.
        time_source: pair by "bag" time (the recorder's receive time, read from the index: nothing else is read)
            or by "header" stamp (the camera's capture time; reads every colour and depth message once on open).
    """

    colour_topic: str | None = None  # several colour streams in a bag are common (raw + rectified)
    depth_topic: str | None = None
    tolerance_ms: float = 15.0  # half a frame at 30 fps: two distinct 30 fps frames are never paired
    depth_scale: float | None = None  # RealSense writes it as the `Depth Units` option
    start_s: float | None = None
    end_s: float | None = None
    every: int = 1
    rate_hz: float | None = None
    register: bool | None = None
    time_source: str = "bag"  # a driver stamps capture time in the header; the bag records arrival

    def __post_init__(self) -> None:
        if not (self.tolerance_ms >= 0):
            raise ValueError(f"RecordingConfig.tolerance_ms must be >= 0, got {self.tolerance_ms!r}")
        if self.depth_scale is not None and not (self.depth_scale > 0):
            raise ValueError(f"RecordingConfig.depth_scale must be > 0 metres per unit, got {self.depth_scale!r}")
        if int(self.every) != self.every or self.every < 1:
            raise ValueError(f"RecordingConfig.every must be an integer >= 1, got {self.every!r}")
        if self.rate_hz is not None and not (self.rate_hz > 0):
            raise ValueError(f"RecordingConfig.rate_hz must be > 0, got {self.rate_hz!r}")
        for name in ("start_s", "end_s"):
            v = getattr(self, name)
            if v is not None and not (v >= 0):
                raise ValueError(f"RecordingConfig.{name} must be >= 0 seconds, got {v!r}")
        if self.time_source not in ("bag", "header"):
            raise ValueError(f"RecordingConfig.time_source must be 'bag' or 'header', got {self.time_source!r}")
        if self.start_s is not None and self.end_s is not None and self.end_s <= self.start_s:
            raise ValueError(f"RecordingConfig.end_s ({self.end_s}) must be after start_s ({self.start_s})")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "RecordingConfig":
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"RecordingConfig has no field(s) {sorted(unknown)}; known: {sorted(known)}")
        return cls(**d)

"""What to read from a recording: topics, pairing tolerance, depth units, time window, subsampling."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from backend.config_json import JsonConfig, require, require_int, require_number, require_str

__all__ = ["RecordingConfig", "TIME_SOURCES"]

TIME_SOURCES = ("bag", "header")  # the recorder's receive time, or the camera's capture stamp


@dataclass(frozen=True)
class RecordingConfig(JsonConfig):
    """Options of `RecordingDataset` (all optional: the defaults read a typical recording as it is). Each field's
    help is also its `python -m backend.data.recording` flag's."""

    colour_topic: str | None = field(default=None, metadata={  # several colour streams are common (raw + rectified)
        "help": "colour image topic (default: the only colour stream; an error lists them when several)"})
    depth_topic: str | None = field(default=None, metadata={
        "help": "depth image topic (default: the only depth stream; an aligned one is preferred)"})
    tolerance_ms: float = field(default=15.0, metadata={  # half a frame at 30 fps: two 30 fps frames never pair
        "help": "largest colour/depth bag-time difference that pairs, ms"})
    depth_scale: float | None = field(default=None, metadata={  # RealSense writes it as the `Depth Units` option
        "help": "metres per depth unit (default: the recording's Depth Units, or 0.001)"})
    start_s: float | None = field(default=None, metadata={
        "help": "seconds from the first colour or depth message (default: the start)"})
    end_s: float | None = field(default=None, metadata={
        "help": "seconds from the first colour or depth message (default: the end)"})
    every: int = field(default=1, metadata={"help": "keep every N-th pair (after the window)"})
    rate_hz: float | None = field(default=None, metadata={
        "help": "keep at most this many pairs per second, after --every (default: all)"})
    register: bool | None = field(default=None, metadata={
        "help": "reproject depth into the colour camera (default: only when the depth is not already aligned)"})
    time_source: Literal["bag", "header"] = field(default="bag", metadata={  # a driver stamps capture time
        "help": "pair by bag (arrival) time from the index, or by header stamps (the camera's capture time; reads "
                "every image once)"})

    def __post_init__(self) -> None:
        c = "RecordingConfig"
        for name in ("colour_topic", "depth_topic"):
            require_str(getattr(self, name), c, name, empty_ok=False, none_ok=True, max_len=1024)
        require_number(self.tolerance_ms, c, "tolerance_ms", lo=0, hi=1e7)
        require(self.depth_scale is None or (require_number(self.depth_scale, c, "depth_scale", lo=0, hi=1e6) is None
                                             and self.depth_scale > 0), c, "depth_scale",
                f"must be > 0 metres per unit, got {self.depth_scale!r}")
        require_int(self.every, c, "every", lo=1, hi=10**6)
        require(self.rate_hz is None or (require_number(self.rate_hz, c, "rate_hz", lo=0, hi=1e6) is None
                                         and self.rate_hz > 0), c, "rate_hz", f"must be > 0, got {self.rate_hz!r}")
        for name in ("start_s", "end_s"):
            require_number(getattr(self, name), c, name, lo=0, hi=1e9, none_ok=True)
        require(self.register is None or isinstance(self.register, bool), c, "register",
                f"must be true, false or null, got {self.register!r}")
        require(self.time_source in TIME_SOURCES, c, "time_source",
                f"must be one of {TIME_SOURCES}, got {self.time_source!r}")
        require(self.start_s is None or self.end_s is None or self.end_s > self.start_s, c, "end_s",
                f"({self.end_s}) must be after start_s ({self.start_s})")

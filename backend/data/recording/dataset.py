"""A recording as an `RGBDDataset`: one frame per colour/depth pair, read lazily from the bag.

Opening reads the bag's index, decodes the first message of each candidate topic (to classify it) and pairs
the timestamps; `dataset[i]` then decodes one colour and one depth message and registers depth to colour.
Frames are `RGBDFrame`s in the colour camera (metres, 0 = missing, no labels: instances are all 0), with
`meta["timestamp_ns"]` (the colour message's bag time), `meta["time_s"]` (from the recording's start), the
topics and message indices they came from, the pairing's summary and `meta["gap_before_s"]` when a gap of the
pairing lies between the previous frame and this one.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from backend.data.dataset import FormatSpec, RGBDDataset, register_format
from backend.data.frame import RGBDFrame
from backend.data.recording.config import RecordingConfig
from backend.data.recording.decode import decode_colour, decode_depth
from backend.data.recording.pairing import Pair, Pairing, pair_by_time
from backend.data.recording.register import register_depth
from backend.data.recording.source import BagSource, is_bag_path
from backend.data.recording.streams import StreamPlan, plan_streams
from backend.errors import CorruptFrameError, DatasetError

__all__ = ["FORMAT_NAME", "RecordingDataset", "open_recording", "select_pairs"]

FORMAT_NAME = "recording"
log = logging.getLogger(__name__)


def select_pairs(pairs: list[Pair], cfg: RecordingConfig, t0: int) -> list[Pair]:
    """The pairs inside the time window, then every N-th, then thinned to at most `rate_hz` per second."""
    out = [p for p in pairs
           if (cfg.start_s is None or p.t_colour - t0 >= cfg.start_s * 1e9)
           and (cfg.end_s is None or p.t_colour - t0 < cfg.end_s * 1e9)]
    out = out[:: cfg.every]
    if cfg.rate_hz is not None:
        step, kept, last = 1e9 / cfg.rate_hz, [], None
        for p in out:
            if last is None or p.t_colour - last >= step * 0.999:
                kept.append(p)
                last = p.t_colour
        out = kept
    return out


class RecordingDataset(RGBDDataset):
    """Frames of a ROS 1 / ROS 2 / MCAP / RealSense recording (see the module docstring).

    Args:
        root: the bag file or ROS 2 bag folder.
        config: topics, tolerance, window, subsampling (`RecordingConfig`).
        split: recordings have no splits; must be None.
    """

    fmt = FORMAT_NAME

    def __init__(self, root: Path, *, split: str | None = None, strict: bool = False,
                 config: RecordingConfig | None = None) -> None:
        if split is not None:
            raise DatasetError(f"a recording has no splits (asked for {split!r}); open it with split=None, or "
                               "extract it (`python -m backend.data.recording extract`) and split that")
        super().__init__(root, split=None, strict=strict)
        self.config = config or RecordingConfig()
        self.source = BagSource(root)
        try:
            self.plan: StreamPlan = plan_streams(self.source, self.config)
            stamps = self.source.header_stamps if self.config.time_source == "header" else self.source.times
            tc = stamps(self.plan.colour_topic)
            td = stamps(self.plan.depth_topic)
            self.pairing: Pairing = pair_by_time(tc, td, tolerance_ns=int(round(self.config.tolerance_ms * 1e6)))
            self.t0 = min(min(tc), min(td))
            self.selected: list[Pair] = select_pairs(self.pairing.pairs, self.config, self.t0)
        except BaseException:
            self.source.close()
            raise
        log.info("recording %s: %s", root, self.pairing.summary())

    @classmethod
    def available_splits(cls) -> tuple[str, ...]:
        return ()

    def close(self) -> None:
        self.source.close()

    def _frame_ids(self) -> list[str]:
        return [f"{k:06d}" for k in range(len(self.selected))]

    def timestamps(self) -> list[float]:
        """Seconds from the recording's start of every frame (colour time), in index order."""
        return [(p.t_colour - self.t0) / 1e9 for p in self.selected]

    def _load(self, frame_id: str) -> RGBDFrame:
        pair = self.selected[int(frame_id)]
        plan = self.plan
        _, cmsg = self.source.read(plan.colour_topic, pair.colour)
        _, dmsg = self.source.read(plan.depth_topic, pair.depth)
        cwhere = f"recording {self.root}: {plan.colour_topic} message {pair.colour}"
        dwhere = f"recording {self.root}: {plan.depth_topic} message {pair.depth}"
        rgb = decode_colour(cmsg, cwhere)
        depth = decode_depth(dmsg, dwhere, scale=plan.depth_scale)
        ck, dk = plan.colour_k, plan.depth_k
        if rgb.shape[:2] != (ck.height, ck.width):
            raise CorruptFrameError(f"{cwhere} is {rgb.shape[1]}x{rgb.shape[0]} but its CameraInfo says "
                                    f"{ck.width}x{ck.height}")
        if depth.shape != (dk.height, dk.width):
            raise CorruptFrameError(f"{dwhere} is {depth.shape[1]}x{depth.shape[0]} but its CameraInfo says "
                                    f"{dk.width}x{dk.height}")
        if not plan.aligned:
            depth = register_depth(depth, dk, ck, plan.T_colour_depth)
        elif depth.shape != rgb.shape[:2]:
            raise CorruptFrameError(f"{dwhere} ({depth.shape[1]}x{depth.shape[0]}) is taken as aligned to colour but "
                                    f"colour is {rgb.shape[1]}x{rgb.shape[0]}; pass register=True")
        meta: dict[str, Any] = {
            "timestamp_ns": pair.t_colour, "depth_timestamp_ns": pair.t_depth,
            "time_s": (pair.t_colour - self.t0) / 1e9, "source": str(self.root),
            "colour_topic": plan.colour_topic, "depth_topic": plan.depth_topic,
            "colour_index": pair.colour, "depth_index": pair.depth, "registered": not plan.aligned,
            "pairing": self.pairing.summary(),
        }
        k = int(frame_id)
        if k > 0:  # a gap of the pairing (dropped frames) between the previous frame and this one
            prev = self.selected[k - 1].t_colour
            gaps = [(a, b) for a, b in self.pairing.gaps if prev <= a and b <= pair.t_colour]
            if gaps:
                meta["gap_before_s"] = max(b - a for a, b in gaps) / 1e9
        return RGBDFrame(rgb=rgb, depth=depth, intrinsics=ck, instances=np.zeros(rgb.shape[:2], np.int32), meta=meta)


def open_recording(path: str | Path, config: RecordingConfig | None = None, *, strict: bool = False
                   ) -> RecordingDataset:
    """Open a recording (bag file or ROS 2 bag folder) as a dataset; `DatasetError` says what is wrong."""
    return RecordingDataset(Path(path).expanduser(), config=config, strict=strict)


register_format(FormatSpec(
    name=FORMAT_NAME,
    detect=is_bag_path,
    opener=RecordingDataset,
    description="a robot recording: ROS 1 .bag, ROS 2 bag (sqlite3 / MCAP), .mcap, RealSense Viewer .bag",
    files=True,
))

"""What `inspect` prints: a recording's topics, rates, resolutions, encodings, the pairing it would use and what
is missing. Built from the index and the first message of each image topic only."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from backend.data.recording.config import RecordingConfig
from backend.data.recording.pairing import pair_by_time
from backend.data.recording.source import BagSource
from backend.data.recording.streams import COMPRESSED, IMAGE, plan_streams
from backend.errors import DatasetError

__all__ = ["inspect_recording", "format_report"]


def _rate(times: list[int]) -> float | None:
    return (len(times) - 1) / ((times[-1] - times[0]) / 1e9) if len(times) > 1 and times[-1] > times[0] else None


def inspect_recording(path: str | Path, config: RecordingConfig | None = None) -> dict[str, Any]:
    """A JSON-able description of a recording (see the module docstring); a plan that can't be made is reported
    under "problem" instead of raised, so the streams are still listed."""
    cfg = config or RecordingConfig()
    with BagSource(path) as src:
        topics = []
        for name, t in src.topics.items():
            row: dict[str, Any] = {"topic": name, "type": t.msgtype, "count": t.count,
                                   "rate_hz": _rate(src.times(name))}
            if t.msgtype in (IMAGE, COMPRESSED) and t.count:
                msg = src.read(name, 0)[1]
                if t.msgtype == IMAGE:
                    row.update(encoding=str(msg.encoding), width=int(msg.width), height=int(msg.height))
                else:
                    row.update(encoding=str(msg.format))
            topics.append(row)
        out: dict[str, Any] = {"path": str(path), "kind": src.kind, "topics": topics}
        try:
            plan = plan_streams(src, cfg)
        except DatasetError as e:
            out["problem"] = str(e)
            return out
        stamps = src.header_stamps if cfg.time_source == "header" else src.times
        tc, td = stamps(plan.colour_topic), stamps(plan.depth_topic)
        pairing = pair_by_time(tc, td, tolerance_ns=int(round(cfg.tolerance_ms * 1e6)))
        out["plan"] = plan.to_dict()
        out["pairing"] = {"pairs": len(pairing.pairs), "unpaired_colour": len(pairing.unpaired_colour),
                          "unpaired_depth": len(pairing.unpaired_depth), "tolerance_ms": cfg.tolerance_ms,
                          "time_source": cfg.time_source,
                          "gaps_s": [[(a - min(tc)) / 1e9, (b - min(tc)) / 1e9] for a, b in pairing.gaps],
                          "summary": pairing.summary()}
        return out


def format_report(rep: dict[str, Any]) -> str:
    """The report as text for a terminal."""
    lines = [f"{rep['path']}  ({rep['kind']} bag)", "", f"{'topic':56s} {'type':32s} {'msgs':>6s} {'Hz':>7s}  image"]
    for t in rep["topics"]:
        rate = f"{t['rate_hz']:.2f}" if t["rate_hz"] else "-"
        img = ""
        if "encoding" in t:
            img = t["encoding"] + (f" {t['width']}x{t['height']}" if "width" in t else "")
        lines.append(f"{t['topic'][:56]:56s} {t['type'][:32]:32s} {t['count']:6d} {rate:>7s}  {img}")
    lines.append("")
    if "problem" in rep:
        lines.append(f"cannot read as RGB-D: {rep['problem']}")
        return "\n".join(lines)
    p = rep["plan"]
    ck, dk = p["colour_intrinsics"], p["depth_intrinsics"]
    lines += [
        f"colour: {p['colour_topic']} ({ck['width']}x{ck['height']}, camera_info {p['colour_info'] or 'MISSING'})",
        f"depth:  {p['depth_topic']} ({dk['width']}x{dk['height']}, camera_info {p['depth_info'] or 'MISSING'}), "
        f"{p['depth_scale']:g} m per unit ({p['depth_scale_source']})",
        "layout: " + ("RealSense Viewer" if p["realsense"] else "ROS camera driver"),
        "registration: " + ("none (depth already aligned to colour)" if p["aligned"]
                            else f"depth -> colour, extrinsic from {p['extrinsic_source']}"),
        f"pairing ({rep['pairing']['time_source']} times): {rep['pairing']['summary']}",
    ]
    lines += [f"missing / assumed: {n}" for n in p["notes"]] or ["missing: nothing"]
    return "\n".join(lines)

"""An evaluation's `instances.jsonl`: appending whole records, reading back only the well-formed ones.

One line per record (an instance seen by one model with one prompt, or a frame without instances). The file only
grows, written by one job at a time; a killed run may leave a torn last line, which the next append removes first
(otherwise the next record would fuse with the fragment and both be lost). Reading skips, and reports, every line
that is not a record: a torn line, a non-UTF-8 byte, JSON that is not an object, a record without its fields or
with a non-finite / out-of-range IoU. Nothing here raises on a bad line.
"""

from __future__ import annotations

import functools
import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["RecordScan", "scan_records", "read_records", "append_records", "record_problem", "done_frames"]


@dataclass(frozen=True)
class RecordScan:
    """What a read of instances.jsonl found: the records and the lines it skipped (1-based number, why)."""

    records: tuple[dict[str, Any], ...]
    skipped: tuple[tuple[int, str], ...]


def _finite(v: Any, lo: float, hi: float) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and lo <= v <= hi


def record_problem(r: Any) -> str | None:
    """Why `r` is not a record of an evaluation (None when it is one)."""
    if not isinstance(r, dict):
        return f"a JSON {type(r).__name__}, not an object"
    if not isinstance(r.get("model"), str) or not isinstance(r.get("frame_index"), int):
        return "no model / frame_index"
    if r.get("empty"):
        return None
    if not isinstance(r.get("prompt"), str) or "instance_id" not in r or "frame_id" not in r:
        return "no prompt / instance_id / frame_id"
    if not _finite(r.get("iou"), 0.0, 1.0) or not _finite(r.get("bf1"), 0.0, 1.0):
        return f"iou / bf1 not a number in [0, 1] (iou {r.get('iou')!r})"
    return None


def scan_records(path: str | Path) -> RecordScan:
    """Read instances.jsonl (missing file: nothing), keeping the well-formed records and naming the rest.

    Parsed once per version of the file (path, inode, size, modification time): the Failures tab redraws and the
    engine's listing read the same file many times while it only grows. Each call returns fresh dicts."""
    path = Path(path)
    try:
        st = path.stat()
    except OSError:
        return RecordScan((), ())
    recs, skipped = _parsed(str(path.resolve()), st.st_ino, st.st_size, st.st_mtime_ns)
    return RecordScan(tuple(dict(r) for r in recs), skipped)


def read_records(path: str | Path) -> list[dict[str, Any]]:
    """The well-formed records of an instances.jsonl (see `scan_records` for the skipped lines)."""
    return list(scan_records(path).records)


@functools.lru_cache(maxsize=32)
def _parsed(path: str, inode: int, size: int, mtime_ns: int) -> tuple[tuple[dict[str, Any], ...],
                                                                          tuple[tuple[int, str], ...]]:
    out, skipped = [], []
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        return (), ((0, f"unreadable: {exc}"),)
    for n, raw in enumerate(data.split(b"\n"), start=1):
        if not raw.strip():
            continue
        try:
            r = json.loads(raw.decode("utf-8"))
        except UnicodeDecodeError:
            skipped.append((n, "not UTF-8"))
            continue
        except ValueError:
            skipped.append((n, "not JSON (a torn line?)"))
            continue
        problem = record_problem(r)
        if problem is None:
            out.append(r)
        else:
            skipped.append((n, problem))
    # a frame redone after a crash cut its batch short appends the whole batch again: the last copy counts
    latest = {(r["frame_index"], r["model"], r.get("instance_id"), r.get("prompt")): r for r in out}
    return tuple(latest.values()), tuple(skipped)


def done_frames(records: Sequence[dict[str, Any]]) -> set[tuple[int, str]]:
    """(frame index, model) pairs whose batch of records is whole (each record says how many its batch holds in
    "batch"; records written before that field count as whole)."""
    count: dict[tuple[int, str], int] = {}
    want: dict[tuple[int, str], int] = {}
    for r in records:
        key = (r["frame_index"], r["model"])
        count[key] = count.get(key, 0) + 1
        b = r.get("batch")
        want[key] = b if isinstance(b, int) and not isinstance(b, bool) else 0
    return {k for k, c in count.items() if c >= want[k]}


def _repair_tail(path: Path) -> None:
    """Cut a torn last line (no newline at the end of the file) so the next record starts on its own line."""
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        return
    if size == 0:
        return
    with open(path, "rb+") as f:
        f.seek(size - 1)
        if f.read(1) == b"\n":
            return
        # the last complete line ends at the last newline; read backwards in blocks to find it
        pos, block = size, 65536
        while pos > 0:
            start = max(0, pos - block)
            f.seek(start)
            chunk = f.read(pos - start)
            i = chunk.rfind(b"\n")
            if i >= 0:
                f.truncate(start + i + 1)
                break
            pos = start
        else:
            f.truncate(0)
        f.flush()
        os.fsync(f.fileno())


def append_records(path: str | Path, records: Sequence[dict[str, Any]]) -> None:
    """Append whole lines and fsync, after cutting a torn tail, so a crash costs at most the frame it hit.

    Raises:
        ValueError: a record holds NaN / infinity (never written).
    """
    path = Path(path)
    lines = "".join(json.dumps(r, allow_nan=False) + "\n" for r in records)  # refuse NaN before touching the file
    _repair_tail(path)
    with open(path, "a", encoding="utf-8") as f:
        f.write(lines)
        f.flush()
        os.fsync(f.fileno())

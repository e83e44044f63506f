"""Reading an evaluation's `instances.jsonl` (light: no torch, so reports and the studio's listing import fast)."""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Any

__all__ = ["read_records"]


def read_records(path: str | Path) -> list[dict[str, Any]]:
    """The records of an `instances.jsonl` (a torn last line, from a killed run, is ignored).

    Parsed once per version of the file (path, inode, size, modification time): the Failures tab redraws and the
    engine's listing read the same file many times while it only grows. Each call returns fresh dicts."""
    path = Path(path)
    try:
        st = path.stat()
    except OSError:
        return []
    return [dict(r) for r in _parsed(str(path.resolve()), st.st_ino, st.st_size, st.st_mtime_ns)]


@functools.lru_cache(maxsize=32)
def _parsed(path: str, inode: int, size: int, mtime_ns: int) -> tuple[dict[str, Any], ...]:
    out = []
    for line in Path(path).read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return tuple(out)

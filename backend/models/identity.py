"""What a model's base weights are: "random:<model>" or "<model>@sha256:<16 hex digits of the weights file>".

Runs, experiment cells, grasp trials and shipped adapters record it, so nothing made on other weights is resumed,
mixed in or shown as current.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

from backend.errors import ConfigError
from backend.models.embedded import weights_path

__all__ = ["base_identity", "file_sha16"]


def base_identity(model: str, weights: str, image_size: int | None = None) -> str:
    """What a run's base weights are, so nothing made on other weights is resumed or mixed in: "random:<model>",
    or "<model>@sha256:<first 16 hex digits of the weights file>" ("embedded" = the file shipped in the repo);
    with "@<image_size>px" appended when the base runs at another input size than its architecture's."""
    suffix = ""
    if image_size is not None:
        from backend.models.registry import model_spec

        suffix = "" if image_size == model_spec(model).image_size else f"@{image_size}px"
    if weights == "random":
        return f"random:{model}{suffix}"
    path = weights_path(model) if weights == "embedded" else Path(weights)
    if not path.is_file():
        raise ConfigError(f"the base weights {path} do not exist")
    return f"{model}@sha256:{file_sha16(path)}{suffix}"


def file_sha16(path: Path) -> str:
    """The first 16 hex digits of a file's sha256 (read in 1 MiB chunks): how weights are identified.

    Cached per (path, inode, size, modification time), so asking again about an unchanged file costs a stat
    (an atomic replace gives a new inode even within the clock's resolution)."""
    st = Path(path).stat()
    return _sha16(str(Path(path).resolve()), st.st_ino, st.st_size, st.st_mtime_ns)


@functools.lru_cache(maxsize=256)
def _sha16(path: str, inode: int, size: int, mtime_ns: int) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]

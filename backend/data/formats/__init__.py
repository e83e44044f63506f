"""Built-in dataset formats, and opening a dataset by its layout.

Importing this package registers each format module with `backend.data.dataset`; `detect_format` and
`open_dataset` then choose among every registered format.
"""

from __future__ import annotations

from pathlib import Path

from backend.data.dataset import RGBDDataset, registered_formats
from backend.data.formats import bop, cleargrasp, graspnet, ocid, repsam, wisdom, ycbv  # noqa: F401  (registers them)
from backend.data.recording import dataset as _recording  # noqa: F401  (registers "recording": bags, MCAP)
from backend.errors import DatasetError

__all__ = ["detect_format", "open_dataset", "registered_formats"]


def detect_format(root: Path) -> str:
    """Name of the format whose layout `root` has; `DatasetError` listing what was looked for otherwise."""
    root = Path(root)
    if not root.exists():
        raise DatasetError(f"dataset root {root} does not exist: check the path (see datasets/README.md)")
    is_file = not root.is_dir()
    hits = [name for name, spec in registered_formats().items() if (spec.files or not is_file) and spec.detect(root)]
    if is_file and not hits:
        raise DatasetError(f"dataset root {root} is a file, not a directory (the only files RepSAM Studio opens are "
                           "recordings: .bag, .mcap, .db3)")
    if not hits:
        known = ", ".join(sorted(registered_formats()))
        raise DatasetError(
            f"{root} has no layout RepSAM Studio recognises (known formats: {known}); "
            "pass fmt= explicitly or see datasets/README.md for the expected layouts"
        )
    if len(hits) > 1:
        raise DatasetError(f"{root} matches several formats ({', '.join(hits)}): pass fmt= to choose one")
    return hits[0]


def open_dataset(
    root: str | Path,
    fmt: str | None = None,
    *,
    split: str | None = None,
    camera: str | None = None,
    strict: bool = False,
) -> RGBDDataset:
    """Open an RGB-D dataset in one of the registered published layouts.

    Args:
        root: the dataset's top directory (or a sub-folder the format accepts).
        fmt: format name (`ocid`, `cleargrasp`, `graspnet`, `wisdom`, `ycbv`, `bop`, `repsam`, `recording`); auto-detected
            from the directory layout when None.
        split: `train` / `val` / `test` (or a format-specific split, see `available_splits()`); None = all.
        camera: sensor to read where a dataset has several (GraspNet: `realsense` | `kinect`).
        strict: raise on the first corrupt frame while iterating instead of reporting and skipping it.
    """
    root = Path(root).expanduser()
    if not root.exists():
        raise DatasetError(f"dataset root {root} does not exist: check the path (see datasets/README.md)")
    name = fmt or detect_format(root)
    specs = registered_formats()
    if name not in specs:
        raise DatasetError(f"unknown dataset format {name!r}; known formats: {', '.join(sorted(specs))}")
    spec = specs[name]
    if split is not None:
        ds_cls = spec.opener
        allowed = getattr(ds_cls, "available_splits", lambda: ())()
        if allowed and split not in allowed:
            raise DatasetError(f"split {split!r} is not one of {name}'s splits {list(allowed)}")
    kwargs = {"split": split, "strict": strict}
    if camera is not None:
        kwargs["camera"] = camera
    try:
        return spec.opener(root, **kwargs)
    except TypeError as e:
        if "camera" in str(e):
            raise DatasetError(f"format {name} has a single sensor; do not pass camera={camera!r}") from e
        raise

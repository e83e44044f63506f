"""The dataset abstraction every format loader implements, and the format registry behind `open_dataset`."""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from backend.data.frame import RGBDFrame
from backend.errors import CorruptFrameError, DatasetError

__all__ = ["RGBDDataset", "FormatSpec", "register_format", "registered_formats", "open_dataset", "detect_format"]

log = logging.getLogger(__name__)


class RGBDDataset(ABC, Sequence):
    """A sized, indexable, lazily loaded sequence of `RGBDFrame`.

    Subclasses implement `_frame_ids()` (the ids of the frames in the chosen split, in a stable order) and
    `_load(frame_id)`. Indexing loads one frame; a corrupt frame raises `CorruptFrameError` from `__getitem__`,
    while iteration (`iter_frames`) reports and skips it unless `strict=True`.
    """

    fmt: str = "?"

    def __init__(self, root: Path, *, split: str | None = None, strict: bool = False) -> None:
        self.root = Path(root)
        self.split = split
        self.strict = strict
        self.skipped: list[tuple[str, str]] = []  # (frame id, reason) of frames skipped while iterating
        self._ids: list[str] | None = None

    # -- to implement -------------------------------------------------------------------------------------
    @abstractmethod
    def _frame_ids(self) -> list[str]:
        """Ids of the frames of `self.split` (all frames when None), stable order."""

    @abstractmethod
    def _load(self, frame_id: str) -> RGBDFrame:
        """Read one frame. Raise `CorruptFrameError` naming the file and the problem when it can't be read."""

    @classmethod
    def available_splits(cls) -> tuple[str, ...]:
        """Names accepted by `split=`."""
        return ("train", "val", "test")

    # -- sequence protocol --------------------------------------------------------------------------------
    @property
    def ids(self) -> list[str]:
        if self._ids is None:
            self._ids = list(self._frame_ids())
        return self._ids

    def __len__(self) -> int:
        return len(self.ids)

    def __getitem__(self, index):  # type: ignore[override]
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        n = len(self)
        if not -n <= index < n:
            raise IndexError(f"frame index {index} out of range for {self.fmt} dataset of {n} frames at {self.root}")
        fid = self.ids[index]
        try:
            frame = self._load(fid)
        except CorruptFrameError:
            raise
        except DatasetError as e:
            raise CorruptFrameError(str(e)) from e
        except (OSError, ValueError, KeyError) as e:
            raise CorruptFrameError(f"{self.fmt} frame {fid!r} under {self.root} could not be read: {e}") from e
        frame.meta.setdefault("dataset", self.fmt)
        frame.meta.setdefault("frame_id", fid)
        frame.meta.setdefault("index", index if index >= 0 else n + index)
        return frame

    def iter_frames(self, indices: Sequence[int] | None = None) -> Iterator[RGBDFrame]:
        """Yield frames, reporting and skipping corrupt ones (recorded in `self.skipped`) unless strict."""
        for i in range(len(self)) if indices is None else indices:
            try:
                yield self[i]
            except CorruptFrameError as e:
                if self.strict:
                    raise
                log.warning("skipping corrupt frame %s: %s", self.ids[i], e)
                self.skipped.append((self.ids[i], str(e)))

    def __iter__(self) -> Iterator[RGBDFrame]:
        return self.iter_frames()

    def __repr__(self) -> str:
        return f"{type(self).__name__}(root={str(self.root)!r}, split={self.split!r}, frames={len(self)})"


@dataclass(frozen=True)
class FormatSpec:
    """A registered dataset format: its name, a cheap detector and the dataset class that reads it."""

    name: str
    detect: Callable[[Path], bool]
    opener: Callable[..., RGBDDataset]
    description: str = ""


_FORMATS: dict[str, FormatSpec] = {}


def register_format(spec: FormatSpec) -> FormatSpec:
    """Add a format to the registry (called by each module in `backend.data.formats`)."""
    _FORMATS[spec.name] = spec
    return spec


def registered_formats() -> dict[str, FormatSpec]:
    """All registered formats, by name."""
    import backend.data.formats  # noqa: F401  (registers the built-in formats)

    return dict(_FORMATS)


def detect_format(root: Path) -> str:
    """Name of the format whose layout `root` has; `DatasetError` listing what was looked for otherwise."""
    root = Path(root)
    if not root.exists():
        raise DatasetError(f"dataset root {root} does not exist: check the path (see datasets/README.md)")
    if not root.is_dir():
        raise DatasetError(f"dataset root {root} is a file, not a directory")
    hits = [name for name, spec in registered_formats().items() if spec.detect(root)]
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
        fmt: format name (`ocid`, `cleargrasp`, `graspnet`, `wisdom`, `ycbv`, `bop`, `repsam`); auto-detected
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

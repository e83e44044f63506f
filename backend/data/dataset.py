"""The dataset abstraction every format loader implements, and the format registry each format module joins
(`backend.data.formats` imports them all and opens a dataset by its format: `open_dataset`)."""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from backend.data.frame import RGBDFrame
from backend.errors import CorruptFrameError, DatasetError

__all__ = ["RGBDDataset", "FormatSpec", "register_format", "registered_formats"]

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
    """A registered dataset format: its name, a cheap detector and the dataset class that reads it.

    `files`: the format's root may be a single file (a recording's `.bag`), not only a folder.
    """

    name: str
    detect: Callable[[Path], bool]
    opener: Callable[..., RGBDDataset]
    description: str = ""
    files: bool = False


_FORMATS: dict[str, FormatSpec] = {}


def register_format(spec: FormatSpec) -> FormatSpec:
    """Add a format to the registry (called by each module in `backend.data.formats`)."""
    _FORMATS[spec.name] = spec
    return spec


def registered_formats() -> dict[str, FormatSpec]:
    """The formats registered so far, by name (importing `backend.data.formats` registers the built-in ones)."""
    return dict(_FORMATS)

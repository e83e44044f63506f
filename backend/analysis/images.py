"""The image sets of a layer-wise analysis: resolving datasets or folders, drawing seed subsets, size checks.

Subsets are drawn per seed. For the domain measure each seed draws three disjoint-by-construction sets: A and
B, two disjoint parts of the source (A vs target is the comparison, A vs B the same-domain floor) and T from
the target, all of one size n. When the datasets are large enough, the seeds' subsets are also disjoint from
each other, so the seeds are independent replicates and their spread is an honest measure of sampling noise.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from backend.data import open_dataset
from backend.data.imageio import read_rgb
from backend.errors import DatasetError

__all__ = ["resolve_images", "draw_subsets", "DomainSubsets", "draw_domain_subsets", "size_warnings", "scene_of",
           "draw_group_halves"]

_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")


class _Rgb:
    __slots__ = ("rgb",)

    def __init__(self, rgb: np.ndarray) -> None:
        self.rgb = rgb


class _ImageFolder(Sequence):
    """A folder of RGB images (sorted by name) as a sequence of objects with `.rgb`."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.paths = sorted(p for p in root.iterdir() if p.suffix.lower() in _IMAGE_SUFFIXES)

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, i):  # type: ignore[override]
        return _Rgb(read_rgb(self.paths[i]))


def resolve_images(data: Any) -> tuple[Sequence, str]:
    """A sequence of frames with `.rgb` and a label, from a dataset, any sequence of frames, or a path.

    Paths open with `backend.data.open_dataset`; a folder of plain RGB images is read as RGB-only frames.
    """
    if isinstance(data, (str, Path)):
        root = Path(data).expanduser()
        if not root.is_dir():
            raise DatasetError(f"dataset {root} does not exist or is not a directory: check the path")
        try:
            return open_dataset(root), str(root)
        except DatasetError:
            folder = _ImageFolder(root)
            if len(folder) == 0:
                raise
            return folder, str(root)
    if not hasattr(data, "__getitem__") or not hasattr(data, "__len__"):
        raise DatasetError(f"expected a dataset path or an indexable sequence of frames with .rgb, got {type(data)}")
    root = getattr(data, "root", None)
    if root is not None:
        return data, str(root)
    return data, _sequence_label(data) if isinstance(data, (list, tuple)) else type(data).__name__


def _sequence_label(frames: Sequence) -> str:
    """'transparent+clutter (24 frames)' for in-memory frames that name their domain or dataset, else the type."""
    names: list[str] = []
    for frame in frames:
        meta = getattr(frame, "meta", None) or {}
        name = meta.get("domain") or meta.get("dataset")
        if name and str(name) not in names:
            names.append(str(name))
    return f"{'+'.join(names)} ({len(frames)} frames)" if names else type(frames).__name__


def draw_subsets(n_available: int, n_images: int, seeds: Sequence[int], *, stream: int = 0) -> list[np.ndarray]:
    """Per seed, a sorted subset of min(n_images, n_available) distinct indices of range(n_available)."""
    if n_available < 2:
        raise DatasetError(f"the analysis needs at least 2 images per dataset, found {n_available}")
    k = min(n_images, n_available)
    return [np.sort(np.random.default_rng([int(s), stream]).choice(n_available, size=k, replace=False))
            for s in seeds]


@dataclass(frozen=True)
class DomainSubsets:
    """Per seed: source part A, source part B (disjoint from A), target T, each of `size` image indices."""

    a: list[np.ndarray]
    b: list[np.ndarray]
    t: list[np.ndarray]
    size: int
    independent: bool  # True when no image is shared between seeds (per domain)


def draw_domain_subsets(n_source: int, n_target: int, n_images: int, seeds: Sequence[int]) -> DomainSubsets:
    """Draw A, B (source, disjoint) and T (target) per seed, each of n = min(n_images, n_source // 2, n_target).

    When n_source >= 2·n·R and n_target >= n·R (R seeds) every seed gets images no other seed sees (one
    permutation per domain, cut into chunks); otherwise each seed draws on its own and subsets overlap.
    """
    if n_source < 4:
        raise DatasetError(f"the same-domain floor needs at least 4 source images (two disjoint halves), found "
                           f"{n_source}: give a larger source set")
    if n_target < 2:
        raise DatasetError(f"the analysis needs at least 2 target images, found {n_target}")
    n, r = min(n_images, n_source // 2, n_target), len(seeds)
    if n < 2:
        raise DatasetError(f"subsets of {n} image are too small; give at least 4 source and 2 target images")
    if n_source >= 2 * n * r and n_target >= n * r:
        ps = np.random.default_rng([*map(int, seeds), 0]).permutation(n_source)
        pt = np.random.default_rng([*map(int, seeds), 1]).permutation(n_target)
        a = [np.sort(ps[2 * n * i:2 * n * i + n]) for i in range(r)]
        b = [np.sort(ps[2 * n * i + n:2 * n * (i + 1)]) for i in range(r)]
        t = [np.sort(pt[n * i:n * (i + 1)]) for i in range(r)]
        return DomainSubsets(a, b, t, n, True)
    a, b, t = [], [], []
    for s in seeds:
        ps = np.random.default_rng([int(s), 0]).permutation(n_source)
        a.append(np.sort(ps[:n]))
        b.append(np.sort(ps[n:2 * n]))
        t.append(np.sort(np.random.default_rng([int(s), 1]).choice(n_target, size=n, replace=False)))
    return DomainSubsets(a, b, t, n, False)


def size_warnings(source_sizes: set[tuple[int, int]], target_sizes: set[tuple[int, int]], *,
                  source: str, target: str) -> list[str]:
    """Warnings when the two image sets differ in resolution or aspect (like must be compared with like).

    Args:
        source_sizes, target_sizes: the distinct (height, width) in pixels of the images that entered.
        source, target: labels of the two sets, named in the message.
    """
    if not source_sizes or not target_sizes or source_sizes == target_sizes:
        return []
    fmt = lambda sizes: ", ".join(f"{w}x{h}" for h, w in sorted(sizes))  # noqa: E731
    aspect = lambda sizes: {round(w / h, 3) for h, w in sizes}  # noqa: E731
    what = "aspect and resolution" if aspect(source_sizes) != aspect(target_sizes) else "resolution"
    return [f"source and target differ in {what}: source {source} is {fmt(source_sizes)}, target {target} is "
            f"{fmt(target_sizes)} (width x height); the shallow blocks then also see the size change. Render or "
            "resize both sets to one size for a like-with-like comparison"]


def scene_of(frame: Any) -> str:
    """The scene a frame belongs to (frames of one scene are correlated): BOP's scene_id, OCID's / repsam's
    sequence, else the frame id's folder; a frame with none of these is its own scene."""
    meta = getattr(frame, "meta", None) or {}
    for key in ("scene_id", "sequence", "scene"):
        if meta.get(key) is not None:
            return str(meta[key])
    fid = str(meta.get("frame_id", meta.get("index", id(frame))))
    return fid.rsplit("/", 1)[0] if "/" in fid else fid


def draw_group_halves(groups: Sequence[str], n_images: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Two scene-disjoint subsets of frame indices: the scenes split at random into two halves (seeded), then up
    to `n_images` frames drawn from each half (as many as the smaller half holds). `groups[i]` is frame i's scene.

    Raises: DatasetError when there are fewer than 2 scenes or a half would hold fewer than 2 frames.
    """
    g = np.asarray([str(x) for x in groups])
    scenes = np.unique(g)
    if scenes.size < 2:
        raise DatasetError(f"scene-disjoint halves need at least 2 scenes, found {scenes.size}")
    rng = np.random.default_rng([int(seed), 7])
    perm = rng.permutation(scenes)
    half = set(perm[: scenes.size // 2].tolist())
    ia, ib = np.flatnonzero([x in half for x in g]), np.flatnonzero([x not in half for x in g])
    n = min(n_images, ia.size, ib.size)
    if n < 2:
        raise DatasetError(f"scene-disjoint halves of {ia.size} and {ib.size} frames are too small for 2 images each")
    return np.sort(rng.choice(ia, n, replace=False)), np.sort(rng.choice(ib, n, replace=False))

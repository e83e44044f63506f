"""Seeded, deterministic train/val/test split helpers shared by the dataset loaders.

All helpers sort their input before shuffling with `numpy.random.default_rng(seed)`, so the result depends
only on the set of items and the seed (not on file-system listing order). Per-stratum splits derive each
stratum's seed from the seed and a stable hash of the stratum's name, so adding a stratum (a scene, an object)
never changes how the others are split.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from backend.config_json import JsonConfig, require, require_int, require_number

__all__ = ["SplitConfig", "partition", "split_by_group", "split_per_stratum", "SPLIT_NAMES"]

T = TypeVar("T")
SPLIT_NAMES = ("train", "val", "test")


@dataclass(frozen=True)
class SplitConfig(JsonConfig):
    """How a pool of items (frames, sequences, scenes) is divided into train / val / test."""

    train: float = 0.70  # share of the pool for training
    val: float = 0.15  # share for validation (model selection)
    test: float = 0.15  # share held out for testing
    seed: int = 0  # shuffling seed; the same seed always gives the same split

    def __post_init__(self) -> None:
        c = "SplitConfig"
        for name in SPLIT_NAMES:
            require_number(getattr(self, name), c, name, lo=0.0, hi=1.0)
        total = self.train + self.val + self.test
        require(abs(total - 1.0) <= 1e-6, c, "train + val + test", f"must be 1, got {total:.6g}")
        require_int(self.seed, c, "seed", lo=0, hi=2**63 - 1)

    @property
    def fractions(self) -> tuple[float, float, float]:
        return (self.train, self.val, self.test)


def _counts(n: int, fractions: Sequence[float]) -> list[int]:
    """Largest-remainder rounding of n·fractions; every split with a positive share gets >= 1 item when n allows."""
    f = np.asarray(fractions, dtype=np.float64)
    exact = f * n
    counts = np.floor(exact).astype(int)
    for i in np.argsort(-(exact - counts), kind="stable")[: n - counts.sum()]:
        counts[i] += 1
    if n >= int((f > 0).sum()):
        for i in np.nonzero((f > 0) & (counts == 0))[0]:  # take one from the largest split
            j = int(np.argmax(counts))
            counts[j] -= 1
            counts[i] += 1
    return counts.tolist()


def _stable_seed(seed: int, key: Hashable) -> int:
    h = hashlib.blake2b(f"{seed}:{key!r}".encode(), digest_size=8).digest()
    return int.from_bytes(h, "little")


def partition(items: Sequence[T], *, fractions: Sequence[float], seed: int) -> list[list[T]]:
    """Shuffle the (sorted, de-duplicated) items with `seed` and cut them into len(fractions) parts.

    Returns:
        one sorted list per fraction; together they cover the items exactly once.
    """
    pool = sorted(set(items))
    order = np.random.default_rng(seed).permutation(len(pool))
    parts, start = [], 0
    for c in _counts(len(pool), fractions):
        parts.append(sorted(pool[i] for i in order[start : start + c]))
        start += c
    return parts


def split_by_group(
    ids: Sequence[str], group_of: Callable[[str], Hashable], *, config: SplitConfig = SplitConfig()
) -> dict[str, list[str]]:
    """Split ids so that all ids of one group (e.g. an OCID sequence) land in the same split.

    Returns:
        {"train": [...], "val": [...], "test": [...]}, each in the input order.
    """
    groups = [group_of(i) for i in ids]
    parts = partition(groups, fractions=config.fractions, seed=config.seed)
    where = {g: name for name, part in zip(SPLIT_NAMES, parts) for g in part}
    out: dict[str, list[str]] = {name: [] for name in SPLIT_NAMES}
    for i, g in zip(ids, groups):
        out[where[g]].append(i)
    return out


def split_per_stratum(
    ids: Sequence[str], stratum_of: Callable[[str], Hashable], *, config: SplitConfig = SplitConfig()
) -> dict[str, list[str]]:
    """Split the ids of every stratum (an object, a scene) separately with the same fractions.

    Returns:
        {"train": [...], "val": [...], "test": [...]}, each in the input order.
    """
    by: dict[Hashable, list[str]] = {}
    for i in ids:
        by.setdefault(stratum_of(i), []).append(i)
    where: dict[str, str] = {}
    for key, members in by.items():
        parts = partition(members, fractions=config.fractions, seed=_stable_seed(config.seed, key))
        where.update({m: name for name, part in zip(SPLIT_NAMES, parts) for m in part})
    out: dict[str, list[str]] = {name: [] for name in SPLIT_NAMES}
    for i in ids:
        out[where[i]].append(i)
    return out

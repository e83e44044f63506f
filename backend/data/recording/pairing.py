"""Pair colour and depth frames by timestamp: pure functions on timestamp lists (nanoseconds).

A colour frame pairs with the depth frame nearest in time when they are at most `tolerance_ns` apart and each
is the other's nearest (one-to-one). A colour frame with no depth within tolerance is left unpaired and
reported, never paired with a farther frame; a gap is a stretch between consecutive pairs longer than
`gap_factor` times the median spacing of the pairs.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Pair", "Pairing", "pair_by_time"]


@dataclass(frozen=True)
class Pair:
    """Indices of one colour and one depth message (per topic, time order) and their bag times (ns)."""

    colour: int
    depth: int
    t_colour: int
    t_depth: int


@dataclass(frozen=True)
class Pairing:
    """The result of pairing: the pairs, what stayed unpaired, and the gaps between pairs.

    Args:
        pairs: one-to-one pairs in colour time order.
        unpaired_colour, unpaired_depth: indices of messages with no partner within the tolerance.
        gaps: (t_start, t_end) ns of stretches between consecutive pairs longer than gap_factor x the median.
        tolerance_ns: the tolerance used.
    """

    pairs: list[Pair]
    unpaired_colour: list[int]
    unpaired_depth: list[int]
    gaps: list[tuple[int, int]] = field(default_factory=list)
    tolerance_ns: int = 0

    def summary(self) -> str:
        """One line for logs and the CLI."""
        ms = self.tolerance_ns / 1e6
        s = (f"{len(self.pairs)} pairs within {ms:g} ms; {len(self.unpaired_colour)} colour and "
             f"{len(self.unpaired_depth)} depth frames unpaired; {len(self.gaps)} gaps")
        if self.gaps:
            more = ", ..." if len(self.gaps) > 5 else ""
            s += " (" + ", ".join(f"{(b - a) / 1e9:.3f} s" for a, b in self.gaps[:5]) + more + ")"
        return s


def _nearest(src: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Index into sorted `ref` of the element nearest each of `src` (ties go to the earlier one)."""
    pos = np.searchsorted(ref, src)
    lo = np.clip(pos - 1, 0, len(ref) - 1)
    hi = np.clip(pos, 0, len(ref) - 1)
    return np.where(np.abs(src - ref[lo]) <= np.abs(ref[hi] - src), lo, hi)


def pair_by_time(t_colour: list[int], t_depth: list[int], *, tolerance_ns: int, gap_factor: float = 1.5) -> Pairing:
    """Pair two timestamp lists (ns, one per message in index order) one-to-one within `tolerance_ns` (see the
    module docstring). Lists need not be sorted (header stamps may not follow arrival order); the pairs are in
    colour time order and their indices are the messages' positions in the given lists."""
    if tolerance_ns < 0:
        raise ValueError(f"tolerance_ns must be >= 0, got {tolerance_ns}")
    oc = np.argsort(np.asarray(t_colour, np.int64), kind="stable")
    od = np.argsort(np.asarray(t_depth, np.int64), kind="stable")
    p = _pair_sorted(np.asarray(t_colour, np.int64)[oc], np.asarray(t_depth, np.int64)[od], int(tolerance_ns),
                     gap_factor)
    return Pairing([Pair(int(oc[q.colour]), int(od[q.depth]), q.t_colour, q.t_depth) for q in p.pairs],
                   sorted(int(oc[i]) for i in p.unpaired_colour), sorted(int(od[j]) for j in p.unpaired_depth),
                   p.gaps, p.tolerance_ns)


def _pair_sorted(tc: np.ndarray, td: np.ndarray, tolerance_ns: int, gap_factor: float) -> Pairing:
    if len(tc) == 0 or len(td) == 0:
        return Pairing([], list(range(len(tc))), list(range(len(td))), [], int(tolerance_ns))
    c2d = _nearest(tc, td)
    d2c = _nearest(td, tc)
    ok = (np.abs(tc - td[c2d]) <= tolerance_ns) & (d2c[c2d] == np.arange(len(tc)))
    ci = np.flatnonzero(ok)
    pairs = [Pair(int(i), int(c2d[i]), int(tc[i]), int(td[c2d[i]])) for i in ci]
    used = set(int(c2d[i]) for i in ci)
    gaps: list[tuple[int, int]] = []
    if len(ci) >= 3:
        ts = tc[ci]
        dt = np.diff(ts)
        med = float(np.median(dt))
        gaps = [(int(ts[k]), int(ts[k + 1])) for k in np.flatnonzero(dt > gap_factor * med)]
    return Pairing(pairs, [int(i) for i in np.flatnonzero(~ok)], [j for j in range(len(td)) if j not in used],
                   gaps, int(tolerance_ns))

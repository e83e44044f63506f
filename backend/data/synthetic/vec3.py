"""3-vectors of many points as three float32 coordinate columns (x, y, z), and row gathers (pure numpy maths).

The renderer works per pixel on ~300k points. Numpy runs an (N, 3) expression with a broadcast operand
(`points + origin`, `d * t[:, None]`) as N inner loops of length 3, and gathers rows (`a[idx]`) slowly; on
contiguous columns every operation is one long loop. The functions here round exactly like the (N, 3)
expressions they replace (same operations in the same order), so results are bit-identical.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["Cols", "columns", "stack", "pack", "dot", "transform", "take", "pick", "rows", "pick_rows"]

Cols = tuple[np.ndarray, np.ndarray, np.ndarray]  # x, y, z: float32[N] each


def columns(a: np.ndarray) -> Cols:
    """The three coordinate columns of float[N, 3] rows, as contiguous float32[N] arrays."""
    a = np.asarray(a, np.float32)
    return tuple(np.ascontiguousarray(a[:, k]) for k in range(3))  # type: ignore[return-value]


def stack(c: Cols, *, out: np.ndarray | None = None) -> np.ndarray:
    """float32[N, 3] rows from three columns (into `out`, a float32[N, 3] array or view, if given)."""
    if out is None:
        out = np.empty((len(c[0]), 3), np.float32)
    for k in range(3):
        out[:, k] = c[k]
    return out


def pack(cols: list[np.ndarray]) -> np.ndarray:
    """float32[N, C] rows from C contiguous float32[N] columns (cv2.merge: ~2x faster than column stores)."""
    n = len(cols[0])
    if n == 0 or len(cols) > 512:
        return np.stack(cols, axis=1).astype(np.float32, copy=False).reshape(n, len(cols))
    return cv2.merge([np.ascontiguousarray(c, np.float32).reshape(n, 1) for c in cols]).reshape(n, len(cols))


def dot(a: Cols, b: Cols) -> np.ndarray:
    """Row-wise dot product float32[N], summed x, y, z in that order (as np.einsum("ij,ij->i") does)."""
    out = a[0] * b[0]
    out += a[1] * b[1]
    out += a[2] * b[2]
    return out


def transform(c: Cols, r: np.ndarray, t: np.ndarray | None = None) -> Cols:
    """Columns of p @ r.T + t: r[i, 0] * x + r[i, 1] * y + r[i, 2] * z + t[i], rounded in that order
    (a BLAS matrix product would fuse and reorder). r: 3x3 rotation, t: [3] offset (cast to float32)."""
    r = np.asarray(r, np.float32)
    t = None if t is None else np.asarray(t, np.float32)
    tmp = np.empty(len(c[0]), np.float32)
    out = []
    for i in range(3):
        o = np.multiply(c[0], r[i, 0])
        o += np.multiply(c[1], r[i, 1], out=tmp)
        o += np.multiply(c[2], r[i, 2], out=tmp)
        if t is not None:
            o += t[i]
        out.append(o)
    return tuple(out)  # type: ignore[return-value]


def take(c: Cols, idx: np.ndarray) -> Cols:
    """The rows `idx` of each column."""
    return tuple(np.take(x, idx) for x in c)  # type: ignore[return-value]


def pick(c: Cols, idx: np.ndarray) -> Cols:
    """`take` for `idx = np.flatnonzero(mask)` of a mask as long as the columns: the columns themselves (no
    copy) when the mask selects every row."""
    return c if len(idx) == len(c[0]) else take(c, idx)


def rows(a: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """a[idx] along the first axis (np.take: numpy's fancy indexing of 2-D rows is ~5x slower)."""
    return np.take(a, idx, axis=0)


def pick_rows(a: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """`rows` for `idx = np.flatnonzero(mask)` with len(mask) == len(a): `a` itself when every row is selected."""
    return a if len(idx) == len(a) else np.take(a, idx, axis=0)

"""The sequences of a dataset: which frames form one recording, in order.

A frame belongs to the sequence named by its meta: `sequence` (the synthetic `sequence` domain, repsam
layout, ordered by `step`) or `video` (YCB-Video, ordered by frame id). Datasets without either have none.
"""

from __future__ import annotations

from typing import Any

from backend.data.dataset import RGBDDataset
from backend.errors import DatasetError

__all__ = ["sequence_key", "dataset_sequences"]


def sequence_key(meta: dict[str, Any]) -> str | None:
    """The sequence a frame belongs to (from its meta), None when the frame is not part of one."""
    if meta.get("sequence") is not None:
        return f"sequence-{meta['sequence']}"
    if meta.get("video") not in (None, "data_syn"):
        return f"video-{meta['video']}"
    return None


def dataset_sequences(ds: RGBDDataset, *, min_frames: int = 2) -> dict[str, list[int]]:
    """Sequence name -> the dataset indices of its frames in recording order (sequences of >= `min_frames`).

    YCB-Video's videos come from its frame ids; other formats' from each frame's meta (every frame is read once).

    Raises DatasetError when the dataset has no sequence (its frames name none in their meta).
    """
    found: dict[str, list[tuple[Any, str, int]]] = {}
    if ds.fmt == "ycbv":  # the video is in the frame id (data/VVVV/FFFFFF): no frame needs reading
        for idx, fid in enumerate(map(str, ds.ids)):
            parts = fid.split("/")
            if parts[0] == "data" and len(parts) == 3:
                found.setdefault(f"video-{parts[1]}", []).append((0, fid, idx))
    for frame in (() if ds.fmt == "ycbv" else ds.iter_frames()):
        key = sequence_key(frame.meta)
        if key is not None:
            idx = int(frame.meta["index"])
            found.setdefault(key, []).append((frame.meta.get("step", 0), str(ds.ids[idx]), idx))
    out = {k: [i for *_, i in sorted(v)] for k, v in sorted(found.items()) if len(v) >= min_frames}
    if not out:
        raise DatasetError(f"{ds.root} has no sequences of {min_frames}+ frames (frames name no `sequence` or "
                           "`video` in their meta): open a sequence dataset (the synthetic `sequence` domain, "
                           "YCB-Video)")
    return out

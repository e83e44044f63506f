"""Extract a recording's frames into the `repsam` layout (for sharing and training), with a provenance file.

Written into a temporary folder beside `out` and renamed into place at the end, so an interrupted or failed
extract leaves nothing at `out`. `provenance.json` records the source bag, topics, the plan, and for every
frame the colour/depth message indices and bag timestamps.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from backend.data.recording.config import RecordingConfig
from backend.data.recording.dataset import RecordingDataset
from backend.data.synthetic.writers import RepsamWriter, write_json
from backend.errors import DatasetError

__all__ = ["extract"]


def _splits(ids: list[str]) -> dict[str, list[str]]:
    """Contiguous 80 / 10 / 10 blocks in time order (neighbouring frames of a recording are near duplicates)."""
    n = len(ids)
    a, b = int(round(0.8 * n)), int(round(0.9 * n))
    return {"train": ids[:a], "val": ids[a:b], "test": ids[b:]}


def extract(bag: str | Path, out: str | Path, *, config: RecordingConfig | None = None, overwrite: bool = False,
            progress: Callable[[int, int], None] | None = None) -> Path:
    """Write every selected pair of `bag` as a repsam dataset at `out`; returns `out`.

    Raises `DatasetError` when `out` exists (unless `overwrite`) or the recording can't be read; a frame that
    can't be decoded aborts the extract (naming topic and message index) and nothing is left at `out`.
    """
    out = Path(out)
    if out.exists() and not overwrite:
        raise DatasetError(f"{out} exists; choose another --out or pass --overwrite")
    ds = RecordingDataset(Path(bag), config=config, strict=True)
    try:
        if len(ds) == 0:
            raise DatasetError(f"recording {bag}: no colour/depth pairs to extract ({ds.pairing.summary()})")
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
        try:
            writer = RepsamWriter(tmp)
            frames_info: list[dict[str, Any]] = []
            for i in range(len(ds)):
                frame = ds[i]  # CorruptFrameError propagates: strict
                writer.write_unit(0, [frame], i, {})
                m = frame.meta
                frames_info.append({"id": f"{i:06d}", "colour_index": m["colour_index"],
                                    "depth_index": m["depth_index"], "colour_timestamp_ns": m["timestamp_ns"],
                                    "depth_timestamp_ns": m["depth_timestamp_ns"]})
                if progress:
                    progress(i + 1, len(ds))
            ids = [f["id"] for f in frames_info]
            k = ds.plan.colour_k
            write_json(tmp / "splits.json", _splits(ids))
            write_json(tmp / "metadata.json", {
                "format": "repsam", "format_version": 1, "generator": "backend.data.recording.extract",
                "generator_version": 1, "domain": "recording", "seed": None, "n_frames": len(ids),
                "width": k.width, "height": k.height, "intrinsics": k.to_dict(), "classes": {}, "params": {}})
            write_json(tmp / "provenance.json", {
                "source": str(Path(bag).resolve()), "bag_kind": ds.source.kind, "extracted_at": time.strftime(
                    "%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "config": ds.config.to_dict(), "plan": ds.plan.to_dict(),
                "pairing": ds.pairing.summary(), "frames": frames_info})
            if out.exists():
                shutil.rmtree(out)
            tmp.chmod(0o755)  # mkdtemp makes it private; datasets are meant to be shared
            tmp.rename(out)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
    finally:
        ds.close()
    return out

"""Loader for the `repsam` layout: RepSAM Studio's own format, written by the synthetic domains.

Layout (format_version 1)::

    <root>/
      metadata.json            {"format": "repsam", "format_version": 1, "generator": ..., "generator_version": ...,
                                "domain": ..., "seed": ..., "n_frames": ..., "width": ..., "height": ...,
                                "intrinsics": {fx, fy, cx, cy, width, height}, "classes": {"1": "box", ...},
                                "params": {...the generator's resolved config...}}
      splits.json              {"train": [frame ids], "val": [...], "test": [...]}  (contiguous blocks; a
                                sequence domain splits by whole sequences, never interleaved)
      frames/<frame id>/       frame ids are zero-padded indices, "000000", "000001", ...
        rgb.png                8-bit RGB (stored as PNG's RGB; cv2 reads it as BGR)
        depth.png              uint16, millimetres, 0 = missing (what the simulated sensor measured)
        instances.png          uint16 (uint8 accepted), 0 = background / support, 1..N = object instances
        semantic.png           optional, uint16 (uint8 accepted) class ids, 0 = background (see "classes")
        depth_gt.png           optional, uint16 mm: the true depth where the sensor's is corrupted (transparent
                               objects); loaded into frame.meta["depth_gt"] as float32 metres
        meta.json              {"intrinsics": {...}, "camera_pose": 4x4 camera-to-world (OpenCV axes, metres),
                                "sequence": int, "step": int, "objects": [...], ...}; optional keys

Every frame loads as an `RGBDFrame` with depth in metres; meta.json's keys are copied into `frame.meta`
(`camera_pose` as a float64 4x4 array).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")
import cv2  # noqa: E402

from backend.data.dataset import FormatSpec, RGBDDataset, register_format  # noqa: E402
from backend.data.frame import CameraIntrinsics, RGBDFrame  # noqa: E402
from backend.errors import CorruptFrameError, DatasetError  # noqa: E402

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "FRAME_FILES", "RepsamDataset", "is_repsam", "frame_id"]

FORMAT_NAME = "repsam"
FORMAT_VERSION = 1
FRAME_FILES = {
    "rgb": "rgb.png", "depth": "depth.png", "instances": "instances.png", "semantic": "semantic.png",
    "depth_gt": "depth_gt.png", "meta": "meta.json",
}
DEPTH_SCALE = 1000.0  # stored units per metre (millimetres)


def frame_id(index: int) -> str:
    """The frame id of the index-th frame ("000042")."""
    return f"{int(index):06d}"


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise
    except (OSError, ValueError) as e:
        raise DatasetError(f"{path} is not valid JSON ({e}); regenerate the dataset") from e


def is_repsam(root: Path) -> bool:
    """Cheap detector: `root/metadata.json` exists and says `"format": "repsam"`."""
    path = Path(root) / "metadata.json"
    if not path.is_file():
        return False
    try:
        return json.loads(path.read_text()).get("format") == FORMAT_NAME
    except (OSError, ValueError, AttributeError):
        return False


class RepsamDataset(RGBDDataset):
    """A dataset in the repsam layout (see the module docstring)."""

    fmt = FORMAT_NAME

    def __init__(self, root: Path, *, split: str | None = None, strict: bool = False) -> None:
        super().__init__(root, split=split, strict=strict)
        meta_path = self.root / "metadata.json"
        if not meta_path.is_file():
            raise DatasetError(f"{self.root} has no metadata.json: it is not a repsam dataset "
                               "(generate one with `python -m backend.data.synthetic`)")
        self.metadata: dict[str, Any] = _read_json(meta_path)
        if self.metadata.get("format") != FORMAT_NAME:
            raise DatasetError(f"{meta_path} says format {self.metadata.get('format')!r}, not 'repsam'")
        version = self.metadata.get("format_version", 1)
        if version > FORMAT_VERSION:
            raise DatasetError(f"{self.root} uses repsam format_version {version}; this RepSAM Studio reads up "
                               f"to {FORMAT_VERSION}: update RepSAM Studio or regenerate the dataset")
        self.frames_dir = self.root / "frames"
        if not self.frames_dir.is_dir():
            raise DatasetError(f"{self.root} has metadata.json but no frames/ folder: the dataset is incomplete, "
                               "regenerate it")
        k = self.metadata.get("intrinsics")
        self._default_k = CameraIntrinsics.from_dict(k) if k else None
        self.classes: dict[int, str] = {int(c): n for c, n in self.metadata.get("classes", {}).items()}

    def _frame_ids(self) -> list[str]:
        if self.split is None:
            return sorted(p.name for p in self.frames_dir.iterdir() if p.is_dir())
        path = self.root / "splits.json"
        if not path.is_file():
            raise DatasetError(f"{self.root} has no splits.json, so split={self.split!r} can't be chosen; "
                               "open it with split=None or regenerate it")
        splits = _read_json(path)
        if self.split not in splits:
            raise DatasetError(f"{path} has no split {self.split!r} (it has {sorted(splits)})")
        return [str(i) for i in splits[self.split]]

    def _png(self, fdir: Path, key: str, *, required: bool) -> np.ndarray | None:
        path = fdir / FRAME_FILES[key]
        if not path.is_file():
            if required:
                raise CorruptFrameError(f"repsam frame {fdir.name!r}: {path} is missing; regenerate the dataset")
            return None
        flag = cv2.IMREAD_COLOR if key == "rgb" else cv2.IMREAD_UNCHANGED
        img = cv2.imread(str(path), flag)
        if img is None:
            raise CorruptFrameError(f"repsam frame {fdir.name!r}: {path} is not a readable PNG (truncated?)")
        if key != "rgb":
            if img.ndim != 2 or img.dtype not in (np.uint8, np.uint16):
                raise CorruptFrameError(f"repsam frame {fdir.name!r}: {path} must be a single-channel 8/16-bit PNG, "
                                        f"got shape {img.shape} dtype {img.dtype}")
            if key in ("depth", "depth_gt") and img.dtype != np.uint16:
                raise CorruptFrameError(f"repsam frame {fdir.name!r}: {path} must be uint16 millimetres, got {img.dtype}")
        return img

    def _load(self, fid: str) -> RGBDFrame:
        fdir = self.frames_dir / fid
        if not fdir.is_dir():
            raise CorruptFrameError(f"repsam frame {fid!r} is listed but {fdir} does not exist; regenerate the dataset")
        meta_path = fdir / FRAME_FILES["meta"]
        meta: dict[str, Any] = _read_json(meta_path) if meta_path.is_file() else {}
        bgr = self._png(fdir, "rgb", required=True)
        depth_mm = self._png(fdir, "depth", required=True)
        inst = self._png(fdir, "instances", required=True)
        sem = self._png(fdir, "semantic", required=False)
        gt_mm = self._png(fdir, "depth_gt", required=False)
        h, w = bgr.shape[:2]
        for key, img in (("depth", depth_mm), ("instances", inst), ("semantic", sem), ("depth_gt", gt_mm)):
            if img is not None and img.shape != (h, w):
                raise CorruptFrameError(f"repsam frame {fid!r}: {FRAME_FILES[key]} is {img.shape[1]}x{img.shape[0]} "
                                        f"but rgb.png is {w}x{h}")
        if "intrinsics" in meta:
            k = CameraIntrinsics.from_dict(meta["intrinsics"])
        elif self._default_k is not None:
            k = self._default_k
        else:
            raise CorruptFrameError(f"repsam frame {fid!r} has no intrinsics in {meta_path} or metadata.json")
        if (k.width, k.height) != (w, h):
            k = k.scaled(w, h)
        out_meta: dict[str, Any] = dict(meta)
        out_meta.pop("intrinsics", None)
        if "camera_pose" in out_meta:
            out_meta["camera_pose"] = np.asarray(out_meta["camera_pose"], np.float64).reshape(4, 4)
        if gt_mm is not None:
            out_meta["depth_gt"] = gt_mm.astype(np.float32) / DEPTH_SCALE
        out_meta["domain"] = self.metadata.get("domain")
        return RGBDFrame(
            rgb=np.ascontiguousarray(bgr[:, :, ::-1]),
            depth=depth_mm.astype(np.float32) / DEPTH_SCALE,
            intrinsics=k,
            instances=inst.astype(np.int32),
            semantic=None if sem is None else sem.astype(np.int32),
            meta=out_meta,
        )


register_format(FormatSpec(
    name=FORMAT_NAME,
    detect=is_repsam,
    opener=RepsamDataset,
    description="RepSAM Studio's own layout (synthetic domains): metadata.json, splits.json, frames/<id>/*.png",
))

"""Loader for ClearGrasp (Sajjan et al. 2020): synthetic renders with EXR depth/instances, real D415/D435 captures."""

from __future__ import annotations

import math
import os
from pathlib import Path

import cv2
import numpy as np

from backend.data.dataset import FormatSpec, RGBDDataset, register_format
from backend.data.frame import CameraIntrinsics, RGBDFrame
from backend.data.imageio import read_exr_channel, read_json, read_label, read_rgb, read_yaml, require_same_size
from backend.data.splits import SplitConfig, split_per_stratum
from backend.errors import CorruptFrameError, DatasetError

__all__ = ["ClearGraspDataset", "CLEARGRASP_FOV"]

# Horizontal / vertical field of view (radians) of the synthetic camera, used when a frame's json is missing.
CLEARGRASP_FOV = (1.2112585, 0.7428327)
FOLDER_SPLITS = ("synthetic-val", "synthetic-test", "real-test", "real-val")
VAL_HOLDOUT = SplitConfig(train=0.9, val=0.1, test=0.0, seed=0)  # paper: 10 % of train held out for val
TOP_DIRS = ("cleargrasp-dataset-train", "cleargrasp-dataset-test-val")


def detect(root: Path) -> bool:
    """ClearGrasp when root is (or holds) a train / test-val release folder, an object folder or a real folder."""
    if any((root / d).is_dir() for d in TOP_DIRS + FOLDER_SPLITS):
        return True
    if (root / "rgb-imgs").is_dir() and (root / "depth-imgs-rectified").is_dir():
        return True
    if next(root.glob("*/rgb-imgs/"), None) is not None and next(root.glob("*/depth-imgs-rectified/"), None):
        return True
    if (root / "camera_intrinsics.yaml").is_file() and next(root.glob("*-transparent-rgb-img.jpg"), None):
        return True
    return any((root / cam / "camera_intrinsics.yaml").is_file() for cam in ("d415", "d435"))


def _folders(root: Path) -> list[tuple[Path, str]]:
    """(folder, kind) for every synthetic object folder ('synthetic') and real camera folder ('real')."""
    out = []
    for dirpath, dirnames, filenames in os.walk(root):
        d = Path(dirpath)
        if "rgb-imgs" in dirnames:
            out.append((d, "synthetic"))
            dirnames[:] = []
        elif "camera_intrinsics.yaml" in filenames:
            out.append((d, "real"))
            dirnames[:] = []
        else:
            dirnames.sort()
            if len(d.relative_to(root).parts) >= 4:
                dirnames[:] = []
    return sorted(out)


def _official_split(folder: Path, kind: str) -> str:
    """The release folder a frame folder belongs to: synthetic-train, synthetic-val, synthetic-test, real-*."""
    for part in reversed(folder.resolve().parts):
        if part in FOLDER_SPLITS:
            return part
    name = folder.resolve().name
    if kind == "synthetic":
        for suffix in ("train", "val", "test"):
            if name.endswith(f"-{suffix}"):
                return f"synthetic-{suffix}"
        return "synthetic-train"
    return "real-test"


class ClearGraspDataset(RGBDDataset):
    """ClearGrasp transparent objects, synthetic (1920x1080) and real (1280x720).

    Layout: `cleargrasp-dataset-train/<obj>-train/{rgb-imgs,depth-imgs-rectified,segmentation-masks,
    variant-masks,json-files}/NNNNNNNNN-*` and `cleargrasp-dataset-test-val/{synthetic-val,synthetic-test}/<obj>-*`
    (same sub-folders) plus `real-test/{d415,d435}/`, `real-val/d435/` (flat: `NNNNNNNNN-transparent-rgb-img.jpg`,
    `-transparent-depth-img.exr`, `-opaque-depth-img.exr`, `-mask.png`, `camera_intrinsics.yaml`). `root` may be
    a folder holding both release folders, either of them, or any folder below.

    `depth` is what a robot's sensor would see; the opaque ground truth is `meta["depth_gt"]` (float32 metres,
    NaN/Inf -> 0). Real: sensor = `transparent-depth-img.exr`, truth = `opaque-depth-img.exr`. Synthetic: truth =
    `depth-rectified.exr` (planar z); the sensor depth is that with the transparent-object pixels removed (0),
    the way ClearGrasp simulates a depth camera's failure on glass. Synthetic instances come from
    `variantMasks.exr` (value 100 + k -> instance k + 1), real instances are the connected components (8-way) of
    the binary mask. `semantic` is 1 = transparent object, 0 = other. Intrinsics: real from
    `camera_intrinsics.yaml`; synthetic fx = (W/2)/tan(fov_x/2) from the json's field of view (default
    `CLEARGRASP_FOV`), principal point at (W/2, H/2) as the dataset states.

    Splits: `train` = synthetic train folders minus 10 % of each object's frames (seed 0), `val` = that 10 %
    (the paper's protocol), `test` = the official test folders (synthetic-test, novel objects, + real-test);
    the release folders themselves: `synthetic-val`, `synthetic-test`, `real-test`, `real-val`.
    """

    fmt = "cleargrasp"

    def __init__(self, root: Path, *, split: str | None = None, strict: bool = False) -> None:
        super().__init__(root, split=split, strict=strict)
        if not self.root.is_dir():
            raise DatasetError(f"ClearGrasp root {self.root} is not a directory")
        self._kind: dict[str, str] = {}

    @classmethod
    def available_splits(cls) -> tuple[str, ...]:
        return ("train", "val", "test") + FOLDER_SPLITS

    def _frame_ids(self) -> list[str]:
        folders = _folders(self.root)
        if not folders:
            raise DatasetError(
                f"no ClearGrasp frame folders under {self.root}: expected <obj>-train/rgb-imgs/ or a real folder "
                "with camera_intrinsics.yaml (see datasets/README.md)"
            )
        ids, official = [], {}
        for folder, kind in folders:
            rel = folder.relative_to(self.root).as_posix()
            pattern, suffix = ("rgb-imgs/*-rgb.jpg", "-rgb") if kind == "synthetic" else ("*-transparent-rgb-img.jpg", "-transparent-rgb-img")
            for p in sorted(folder.glob(pattern)):
                fid = p.stem[: -len(suffix)] if rel == "." else f"{rel}/{p.stem[: -len(suffix)]}"
                ids.append(fid)
                self._kind[fid] = kind
                official[fid] = _official_split(folder, kind)
        if self.split is None:
            return ids
        if self.split in FOLDER_SPLITS:
            return [i for i in ids if official[i] == self.split]
        if self.split == "test":
            return [i for i in ids if official[i] in ("synthetic-test", "real-test")]
        train = [i for i in ids if official[i] == "synthetic-train"]
        return split_per_stratum(train, lambda i: i.rpartition("/")[0], config=VAL_HOLDOUT)[self.split]

    # -- loading -------------------------------------------------------------------------------------------
    def _load(self, frame_id: str) -> RGBDFrame:
        rel, _, prefix = frame_id.rpartition("/")
        folder = self.root / rel
        if self._kind.get(frame_id) == "synthetic" or (folder / "rgb-imgs").is_dir():
            return self._load_synthetic(folder, prefix)
        return self._load_real(folder, prefix)

    def _load_synthetic(self, folder: Path, p: str) -> RGBDFrame:
        rgb_p = folder / "rgb-imgs" / f"{p}-rgb.jpg"
        depth_p = folder / "depth-imgs-rectified" / f"{p}-depth-rectified.exr"
        seg_p = folder / "segmentation-masks" / f"{p}-segmentation-mask.png"
        var_p = folder / "variant-masks" / f"{p}-variantMasks.exr"
        json_p = folder / "json-files" / f"{p}-masks.json"
        rgb = read_rgb(rgb_p)
        depth_gt = read_exr_channel(depth_p)
        require_same_size(rgb_p, rgb, depth_p, depth_gt)
        depth_gt = np.where(np.isfinite(depth_gt) & (depth_gt > 0), depth_gt, 0).astype(np.float32)
        variant = read_exr_channel(var_p)
        require_same_size(rgb_p, rgb, var_p, variant)
        v = np.rint(np.nan_to_num(variant)).astype(np.int32)
        instances = np.where(v >= 100, v - 99, 0).astype(np.int32)
        if seg_p.exists():
            seg = read_label(seg_p)
            require_same_size(rgb_p, rgb, seg_p, seg)
            transparent = seg > 0
        else:
            transparent = instances > 0
        info = read_json(json_p) if json_p.exists() else {}
        h, w = rgb.shape[:2]
        try:
            fov = info.get("camera", {}).get("field_of_view", {})
            fov_x, fov_y = float(fov.get("x_axis_rads", CLEARGRASP_FOV[0])), float(fov.get("y_axis_rads", CLEARGRASP_FOV[1]))
            K = CameraIntrinsics((w / 2) / math.tan(fov_x / 2), (h / 2) / math.tan(fov_y / 2), w / 2, h / 2, w, h)
        except (TypeError, ValueError, AttributeError) as e:
            raise CorruptFrameError(f"{json_p}: camera field of view is not readable ({e})") from e
        by_value = (info.get("variants") or {}).get("masks_and_poses_by_pixel_value") or {}
        objects = {}
        for key, entry in by_value.items():
            if str(key).isdigit() and int(key) >= 100 and isinstance(entry, dict):
                objects[int(key) - 99] = {"variant_uri": entry.get("variant_uri"), "instance_number": entry.get("instance_number")}
        meta = {
            "depth_gt": depth_gt,
            "official_split": _official_split(folder, "synthetic"),
            "synthetic": True,
            "objects": objects,
            "intrinsics_source": "json field of view" if info else "default field of view",
            "files": {"rgb": str(rgb_p), "depth_gt": str(depth_p), "instances": str(var_p)},
        }
        depth = np.where(transparent, 0, depth_gt).astype(np.float32)
        return RGBDFrame(rgb, depth, K, instances, transparent.astype(np.int32), meta)

    def _load_real(self, folder: Path, p: str) -> RGBDFrame:
        rgb_p = folder / f"{p}-transparent-rgb-img.jpg"
        depth_p = folder / f"{p}-transparent-depth-img.exr"
        gt_p = folder / f"{p}-opaque-depth-img.exr"
        mask_p = folder / f"{p}-mask.png"
        cam_p = folder / "camera_intrinsics.yaml"
        rgb = read_rgb(rgb_p)
        depth = read_exr_channel(depth_p)
        require_same_size(rgb_p, rgb, depth_p, depth)
        meta: dict = {"official_split": _official_split(folder, "real"), "synthetic": False, "camera": folder.name}
        if gt_p.exists():
            gt = read_exr_channel(gt_p)
            require_same_size(rgb_p, rgb, gt_p, gt)
            meta["depth_gt"] = np.where(np.isfinite(gt) & (gt > 0), gt, 0).astype(np.float32)
        mask = read_label(mask_p) > 0
        require_same_size(rgb_p, rgb, mask_p, mask)
        _, comps = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
        cam = read_yaml(cam_p)
        h, w = rgb.shape[:2]
        try:
            K = CameraIntrinsics(
                float(cam["fx"]), float(cam["fy"]), float(cam["cx"]), float(cam["cy"]),
                int(cam.get("xres", w)), int(cam.get("yres", h)),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise CorruptFrameError(f"{cam_p}: needs numeric fx, fy, cx, cy (and xres, yres): {e}") from e
        if (K.width, K.height) != (w, h):
            K = K.scaled(w, h)
        meta["files"] = {"rgb": str(rgb_p), "depth": str(depth_p), "mask": str(mask_p), "intrinsics": str(cam_p)}
        meta["intrinsics_source"] = str(cam_p.name)
        return RGBDFrame(rgb, depth, K, comps.astype(np.int32), mask.astype(np.int32), meta)


register_format(
    FormatSpec(
        name="cleargrasp",
        detect=detect,
        opener=ClearGraspDataset,
        description="ClearGrasp: synthetic <obj>-train/val/test folders and real-test/real-val captures",
    )
)

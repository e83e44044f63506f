"""Loader for GraspNet-1Billion (Fang et al. 2020): `scenes/scene_NNNN/{realsense,kinect}/{rgb,depth,label,meta}`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from backend.data.dataset import FormatSpec, RGBDDataset, register_format
from backend.data.frame import CameraIntrinsics, RGBDFrame
from backend.data.imageio import read_depth_png, read_label, read_mat, read_npy, read_rgb, require_same_size
from backend.errors import CorruptFrameError, DatasetError

__all__ = ["GraspNetDataset", "GRASPNET_SPLITS", "GRASPNET_DEFAULT_INTRINSICS"]

CAMERAS = ("realsense", "kinect")
# Zero-based scene numbers, inclusive ranges. The paper's table says "1-100 / 101-120 / 121-190": those are
# one-based counts of the folders scene_0000..scene_0189, i.e. 0-99 / 100-119 / 120-189 here.
GRASPNET_SPLITS: dict[str, tuple[int, int]] = {
    "train": (0, 99),
    "val": (100, 119),
    "test": (120, 189),
    "test_seen": (100, 129),  # the official GraspNet test splits
    "test_similar": (130, 159),
    "test_novel": (160, 189),
}
# Only used when a scene has neither meta/*.mat nor camK.npy (1280x720).
GRASPNET_DEFAULT_INTRINSICS = {
    "realsense": CameraIntrinsics(927.17, 927.37, 651.32, 349.62, 1280, 720),
    "kinect": CameraIntrinsics(631.55, 631.21, 638.44, 366.50, 1280, 720),
}


def _scenes_dir(root: Path) -> Path | None:
    if (root / "scenes").is_dir():
        return root / "scenes"
    if next(root.glob("scene_*/realsense"), None) or next(root.glob("scene_*/kinect"), None):
        return root
    return None


def detect(root: Path) -> bool:
    """GraspNet when root holds scenes/scene_*/{realsense,kinect}, is scenes/ itself, or is one scene folder."""
    if root.name.startswith("scene_") and any((root / c).is_dir() for c in CAMERAS):
        return True
    sd = root / "scenes" if (root / "scenes").is_dir() else root
    return any(next(sd.glob(f"scene_*/{c}"), None) is not None for c in CAMERAS)


def _scene_number(name: str) -> int:
    try:
        return int(name.split("_", 1)[1])
    except (IndexError, ValueError):
        return -1


class GraspNetDataset(RGBDDataset):
    """GraspNet-1Billion: 190 cluttered scenes x 256 views, each seen by a RealSense D435 and a Kinect 4 Azure.

    Layout: `graspnet/scenes/scene_NNNN/<camera>/{rgb,depth,label}/VVVV.png, meta/VVVV.mat, camK.npy`; `root`
    may be `graspnet/`, `scenes/` or one `scene_NNNN/`. `camera="realsense"` (default) or `"kinect"`: every scene
    has both. RGB 1280x720 8-bit PNG; depth uint16 PNG / `factor_depth` (meta.mat, 1000 = mm) -> metres.
    Labels: 0 = background and table, k = obj_id + 1 (1..88, one-based like meta's `cls_indexes`; `models/`,
    `object_id_list.txt` and `grasp_label/` are zero-based). Each object occurs once per scene, so the label is
    both `instances` and `semantic` (ids kept, not renumbered, so they are stable across views);
    `meta["obj_ids"]` lists the zero-based ids of the frame's objects. Intrinsics: `meta.mat`
    `intrinsic_matrix`, else `camK.npy`, else `GRASPNET_DEFAULT_INTRINSICS`.

    Splits by zero-based scene number (`GRASPNET_SPLITS`): the paper's `train` 0-99, `val` 100-119, `test`
    120-189 (the paper's "1-100 / 101-120 / 121-190" counted from one), plus the official `test_seen`
    100-129, `test_similar` 130-159, `test_novel` 160-189 (note the paper's `val` overlaps `test_seen`).
    """

    fmt = "graspnet"

    def __init__(self, root: Path, *, split: str | None = None, strict: bool = False, camera: str = "realsense") -> None:
        super().__init__(root, split=split, strict=strict)
        if camera not in CAMERAS:
            raise DatasetError(f"GraspNet camera must be one of {list(CAMERAS)}, got {camera!r}")
        self.camera = camera
        if self.root.name.startswith("scene_") and any((self.root / c).is_dir() for c in CAMERAS):
            self.scenes_dir, self._only = self.root.parent, self.root.name
        else:
            self.scenes_dir, self._only = _scenes_dir(self.root), None
        if self.scenes_dir is None:
            raise DatasetError(f"{self.root} has no scenes/scene_NNNN/{camera}/ folders (see datasets/README.md)")

    @classmethod
    def available_splits(cls) -> tuple[str, ...]:
        return tuple(GRASPNET_SPLITS)

    def _frame_ids(self) -> list[str]:
        names = [self._only] if self._only else sorted(p.name for p in self.scenes_dir.glob("scene_*") if p.is_dir())
        if self.split is not None:
            lo, hi = GRASPNET_SPLITS[self.split]
            names = [n for n in names if lo <= _scene_number(n) <= hi]
        ids = []
        for n in names:
            rgb_dir = self.scenes_dir / n / self.camera / "rgb"
            ids += [f"{n}/{p.stem}" for p in sorted(rgb_dir.glob("*.png"))]
        if not ids and self.split is None:
            raise DatasetError(f"no {self.camera}/rgb/*.png frames under {self.scenes_dir}: is camera= right?")
        return ids

    def _load(self, frame_id: str) -> RGBDFrame:
        scene, view = frame_id.split("/")
        d = self.scenes_dir / scene / self.camera
        rgb_p, depth_p, label_p, meta_p = (d / "rgb" / f"{view}.png", d / "depth" / f"{view}.png",
                                           d / "label" / f"{view}.png", d / "meta" / f"{view}.mat")
        rgb = read_rgb(rgb_p)
        h, w = rgb.shape[:2]
        meta_mat = read_mat(meta_p) if meta_p.exists() else {}
        try:
            factor = float(np.asarray(meta_mat.get("factor_depth", 1000.0)).reshape(-1)[0])
            cls = np.asarray(meta_mat.get("cls_indexes", np.zeros((1, 0)))).reshape(-1).astype(np.int64)
        except (ValueError, IndexError) as e:
            raise CorruptFrameError(f"{meta_p}: factor_depth / cls_indexes are not numeric ({e})") from e
        depth = read_depth_png(depth_p, metres_per_unit=1.0 / factor)
        require_same_size(rgb_p, rgb, depth_p, depth)
        label = read_label(label_p)
        require_same_size(rgb_p, rgb, label_p, label)
        if "intrinsic_matrix" in meta_mat:
            K, source = CameraIntrinsics.from_matrix(meta_mat["intrinsic_matrix"], w, h), meta_p.name
        elif (d / "camK.npy").exists():
            K, source = CameraIntrinsics.from_matrix(read_npy(d / "camK.npy"), w, h), "camK.npy"
        else:
            K, source = GRASPNET_DEFAULT_INTRINSICS[self.camera].scaled(w, h), "default"
        meta = {
            "scene": scene,
            "view": int(view),
            "camera": self.camera,
            "obj_ids": (cls - 1).tolist() if cls.size else sorted(int(i) - 1 for i in np.unique(label) if i > 0),
            "intrinsics_source": source,
            "files": {"rgb": str(rgb_p), "depth": str(depth_p), "label": str(label_p), "meta": str(meta_p)},
        }
        if "poses" in meta_mat:
            meta["poses"] = np.asarray(meta_mat["poses"], dtype=np.float32)  # (3, 4, N) object-to-camera
        return RGBDFrame(rgb, depth, K, label, label, meta)


register_format(
    FormatSpec(
        name="graspnet",
        detect=detect,
        opener=GraspNetDataset,
        description="GraspNet-1Billion: scenes/scene_NNNN/{realsense,kinect}/{rgb,depth,label,meta}",
    )
)

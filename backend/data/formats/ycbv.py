"""Loader for YCB-Video in its original PoseCNN layout (Xiang et al. 2018): `data/NNNN/NNNNNN-{color,depth,label,meta}`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from backend.data.dataset import FormatSpec, RGBDDataset, register_format
from backend.data.frame import CameraIntrinsics, RGBDFrame
from backend.data.imageio import read_depth_png, read_label, read_mat, read_rgb, require_same_size
from backend.errors import CorruptFrameError, DatasetError

__all__ = ["YCBVideoDataset", "YCBV_CAMERAS"]

# Used only when a frame's meta.mat lacks intrinsic_matrix: videos 0000-0059 are the UW camera, 0060+ CMU.
YCBV_CAMERAS = {
    "uw": CameraIntrinsics(1066.778, 1067.487, 312.9869, 241.3109, 640, 480),
    "cmu": CameraIntrinsics(1077.836, 1078.189, 323.7872, 279.6921, 640, 480),
}
YCBV_FACTOR_DEPTH = 10000.0  # depth PNG units per metre (not 1000)
LISTS = {"train": "train.txt", "val": "val.txt", "test": "keyframe.txt"}


def detect(root: Path) -> bool:
    """YCB-Video (original) when root has image_sets/keyframe.txt, or data/ next to cameras/ or image_sets/."""
    if (root / "image_sets" / "keyframe.txt").is_file():
        return True
    return (root / "data").is_dir() and ((root / "cameras").is_dir() or (root / "image_sets").is_dir())


def _read_list(path: Path) -> list[str]:
    if not path.is_file():
        raise DatasetError(f"{path} is missing: YCB-Video's split lists live in image_sets/ (see datasets/README.md)")
    out = []
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        line = line.strip()
        if line:
            out.append(line if line.startswith(("data/", "data_syn/")) else f"data/{line}")
    return out


class YCBVideoDataset(RGBDDataset):
    """YCB-Video (PoseCNN release): 92 real videos of 21 YCB objects, plus 80k synthetic frames in `data_syn/`.

    Layout: `YCB_Video_Dataset/data/VVVV/FFFFFF-{color.png,depth.png,label.png,meta.mat}`,
    `image_sets/{train,val,keyframe}.txt` (lines `0048/000001`, or `data_syn/000000` for synthetic frames).
    RGB 640x480 PNG (RGBA in data_syn: alpha dropped); depth uint16 PNG / `factor_depth` (meta.mat, 10000 per
    metre) -> metres; labels uint8, 0 = background, 1..21 = class index in classes.txt order. Each class occurs
    once per frame, so the label is both `semantic` and `instances` (ids kept); `meta["cls_indexes"]` lists the
    annotated classes. Intrinsics from meta.mat `intrinsic_matrix` (two cameras: UW for videos 0-59, CMU for
    60-91), else `YCBV_CAMERAS`.

    Splits (the keyframe protocol): `train` = `image_sets/train.txt`, `test` = `image_sets/keyframe.txt`,
    `val` = `image_sets/val.txt` minus the keyframes (val.txt covers the test videos 48-59, so without this the
    two would overlap). No split = the union of the three lists (or, without image_sets/, every frame in data/).
    """

    fmt = "ycbv"

    def __init__(self, root: Path, *, split: str | None = None, strict: bool = False) -> None:
        super().__init__(root, split=split, strict=strict)
        if not (self.root / "data").is_dir() and not (self.root / "data_syn").is_dir():
            raise DatasetError(f"{self.root} has no data/ folder: not a YCB-Video (PoseCNN layout) root")

    @classmethod
    def available_splits(cls) -> tuple[str, ...]:
        return ("train", "val", "test")

    def _frame_ids(self) -> list[str]:
        sets = self.root / "image_sets"
        if self.split == "val":
            keys = set(_read_list(sets / LISTS["test"]))
            return [i for i in _read_list(sets / LISTS["val"]) if i not in keys]
        if self.split is not None:
            return _read_list(sets / LISTS[self.split])
        if sets.is_dir():
            seen: dict[str, None] = {}
            for name in ("train", "val", "test"):
                if (sets / LISTS[name]).is_file():
                    seen.update(dict.fromkeys(_read_list(sets / LISTS[name])))
            if seen:
                return list(seen)
        return [f"data/{p.parent.name}/{p.name[: -len('-color.png')]}" for p in sorted((self.root / "data").glob("*/*-color.png"))]

    def _load(self, frame_id: str) -> RGBDFrame:
        base = self.root / frame_id
        rgb_p, depth_p, label_p, meta_p = (base.parent / f"{base.name}-{s}" for s in ("color.png", "depth.png", "label.png", "meta.mat"))
        rgb = read_rgb(rgb_p)
        h, w = rgb.shape[:2]
        meta_mat = read_mat(meta_p)
        try:
            factor = float(np.asarray(meta_mat.get("factor_depth", YCBV_FACTOR_DEPTH)).reshape(-1)[0])
            cls = np.asarray(meta_mat.get("cls_indexes", np.zeros((0, 1)))).reshape(-1).astype(np.int64)
        except (ValueError, IndexError) as e:
            raise CorruptFrameError(f"{meta_p}: factor_depth / cls_indexes are not numeric ({e})") from e
        depth = read_depth_png(depth_p, metres_per_unit=1.0 / factor)
        require_same_size(rgb_p, rgb, depth_p, depth)
        label = read_label(label_p)
        require_same_size(rgb_p, rgb, label_p, label)
        parts = frame_id.split("/")
        if "intrinsic_matrix" in meta_mat:
            K, source = CameraIntrinsics.from_matrix(meta_mat["intrinsic_matrix"], w, h), meta_p.name
        else:
            video = int(parts[1]) if parts[0] == "data" and parts[1].isdigit() else 0
            cam = "uw" if video < 60 else "cmu"
            K, source = YCBV_CAMERAS[cam].scaled(w, h), f"default ({cam} camera)"
        meta = {
            "video": parts[1] if parts[0] == "data" else "data_syn",
            "synthetic": parts[0] == "data_syn",
            "cls_indexes": cls.tolist(),
            "intrinsics_source": source,
            "files": {"rgb": str(rgb_p), "depth": str(depth_p), "label": str(label_p), "meta": str(meta_p)},
        }
        if "poses" in meta_mat:
            meta["poses"] = np.asarray(meta_mat["poses"], dtype=np.float32)  # (3, 4, N) object-to-camera
        return RGBDFrame(rgb, depth, K, label, label, meta)


register_format(
    FormatSpec(
        name="ycbv",
        detect=detect,
        opener=YCBVideoDataset,
        description="YCB-Video (PoseCNN layout): data/VVVV/FFFFFF-{color,depth,label,meta} + image_sets/",
    )
)

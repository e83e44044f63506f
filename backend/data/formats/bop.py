"""Loader for any dataset in the BOP format (LINEMOD `lm`, `lmo`, `ycbv`, `tless`, ...): `<split>/<scene>/{rgb,depth,mask_visib}`."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from backend.data.dataset import FormatSpec, RGBDDataset, register_format
from backend.data.frame import CameraIntrinsics, RGBDFrame
from backend.data.imageio import read_depth_png, read_json, read_label, read_rgb, require_same_size
from backend.data.splits import SplitConfig, split_by_group, split_per_stratum
from backend.errors import CorruptFrameError, DatasetError

__all__ = ["BOPDataset", "BOP_HOLDOUT"]

BOP_FOLDERS = ("test", "val", "train", "train_pbr", "train_real", "train_synt", "test_primesense", "train_primesense")
BOP_HOLDOUT = SplitConfig(train=0.70, val=0.15, test=0.15, seed=0)  # paper: 15 % per object for testing
PARTIAL_ANNOTATION = {"lm"}  # LINEMOD test images annotate only the scene's own object


def detect(root: Path) -> bool:
    """BOP when root is a scene (scene_camera.json), a split folder of scenes, or a dataset top with camera*.json."""
    if (root / "scene_camera.json").is_file() or next(root.glob("*/scene_camera.json"), None) is not None:
        return True
    return next(root.glob("camera*.json"), None) is not None and next(root.glob("*/*/scene_camera.json"), None) is not None


def _scene_dirs(folder: Path) -> list[Path]:
    return sorted(d for d in folder.iterdir() if d.is_dir() and (d / "scene_camera.json").is_file())


class BOPDataset(RGBDDataset):
    """A BOP-format dataset: LINEMOD (`lm`), LINEMOD-Occluded (`lmo`), YCB-V BOP (`ycbv`) or any other.

    Layout: `<ds>/camera[_*].json`, `<ds>/<split folder>/<scene:06d>/{rgb/<im:06d>.png|jpg, depth/<im:06d>.png,
    mask_visib/<im:06d>_<gt:06d>.png, scene_camera.json, scene_gt.json}`; `root` may be `<ds>`, one split folder
    or one scene. Depth uint16 PNG x `depth_scale` (per image in scene_camera.json, else camera.json) = mm ->
    metres. Instances from `mask_visib` (uint8 {0, 255}): ground-truth entry k of `scene_gt[im_id]` is instance
    k + 1; `semantic` holds its `obj_id` (1-based BOP object ids). Intrinsics: per-image `cam_K`. Grey-only
    datasets (`gray/`) are replicated to RGB. Pitfall: LINEMOD (`lm`) test images annotate only the scene's own
    object although others are visible, so unannotated pixels are not necessarily background:
    `meta["partial_annotation"]` is True there (use `lmo` for multi-object evaluation).

    Splits: `train` / `val` / `test` = the paper's per-object holdout, 70 / 15 / 15 % of the images of each
    scene of the BOP `test` folder (each LINEMOD test scene shows one object, so this is per object), seed 0 —
    when no scene has enough images for that (fewer than 7, e.g. one image per scene), whole scenes are held out;
    `bop-<folder>` = all images of that BOP folder (`bop-test`, `bop-train_pbr`, ...); `bop19` = the images listed
    in `test_targets_bop19.json`.
    """

    fmt = "bop"

    def __init__(self, root: Path, *, split: str | None = None, strict: bool = False) -> None:
        super().__init__(root, split=split, strict=strict)
        r = self.root
        if (r / "scene_camera.json").is_file():
            self.top, scenes = r.parent.parent, [(r.parent.name, r)]
        elif next(r.glob("*/scene_camera.json"), None) is not None:
            self.top, scenes = r.parent, [(r.name, d) for d in _scene_dirs(r)]
        else:
            self.top = r
            scenes = [(f.name, d) for f in sorted(r.iterdir()) if f.is_dir() for d in _scene_dirs(f)]
        if not scenes:
            raise DatasetError(f"no BOP scenes (folders with scene_camera.json) under {r} (see datasets/README.md)")
        self.scenes: dict[str, Path] = {f"{folder}/{d.name}": d for folder, d in scenes}
        self._json: dict[Path, dict] = {}
        cams = sorted(self.top.glob("camera*.json"))
        self.camera_json = read_json(cams[0]) if cams else {}

    @classmethod
    def available_splits(cls) -> tuple[str, ...]:
        return ("train", "val", "test", "bop19") + tuple(f"bop-{f}" for f in BOP_FOLDERS)

    def _scene_json(self, path: Path) -> dict:
        if path not in self._json:
            data = read_json(path)
            if not isinstance(data, dict):
                raise CorruptFrameError(f"{path}: expected a JSON object keyed by image id")
            self._json[path] = data
        return self._json[path]

    def _frame_ids(self) -> list[str]:
        ids = []
        for key, d in self.scenes.items():
            cam = self._scene_json(d / "scene_camera.json")
            try:
                ids += [f"{key}/{int(k):06d}" for k in sorted(cam, key=int)]
            except ValueError as e:
                raise DatasetError(f"{d / 'scene_camera.json'}: keys must be image ids ({e})") from e
        s = self.split
        if s is None:
            return ids
        if s.startswith("bop-"):
            return [i for i in ids if i.split("/")[0] == s[4:]]
        if s == "bop19":
            targets = read_json(self.top / "test_targets_bop19.json")
            try:
                wanted = {f"{int(t['scene_id']):06d}/{int(t['im_id']):06d}" for t in targets}
            except (TypeError, KeyError, ValueError) as e:
                raise DatasetError(f"{self.top / 'test_targets_bop19.json'}: needs scene_id and im_id ({e})") from e
            return [i for i in ids if i.split("/")[0] == "test" and i.split("/", 1)[1] in wanted]
        pool = [i for i in ids if i.split("/")[0] == "test"]
        if not pool:
            raise DatasetError(f"the {s!r} holdout is drawn from the BOP test/ folder, which is not under {self.root}")
        scene_of = lambda i: i.rsplit("/", 1)[0]  # noqa: E731
        sizes = Counter(scene_of(i) for i in pool)
        if max(sizes.values()) * min(BOP_HOLDOUT.fractions) < 1:
            # no scene holds enough images for a per-scene holdout (e.g. one image per scene): hold out scenes
            return split_by_group(pool, scene_of, config=BOP_HOLDOUT)[s]
        return split_per_stratum(pool, scene_of, config=BOP_HOLDOUT)[s]

    @staticmethod
    def _image(d: Path, sub: tuple[str, ...], stem: str, exts: tuple[str, ...]) -> Path:
        for s in sub:
            for e in exts:
                if (p := d / s / f"{stem}{e}").exists():
                    return p
        return d / sub[0] / f"{stem}{exts[0]}"

    def _load(self, frame_id: str) -> RGBDFrame:
        key, im = frame_id.rsplit("/", 1)
        d = self.scenes[key]
        im_id = str(int(im))
        cam_p = d / "scene_camera.json"
        cam = self._scene_json(cam_p).get(im_id)
        if cam is None:
            raise CorruptFrameError(f"{cam_p}: no entry for image {im_id}")
        rgb_p = self._image(d, ("rgb", "gray"), im, (".png", ".jpg", ".tif"))
        depth_p = self._image(d, ("depth",), im, (".png", ".tif"))
        rgb = read_rgb(rgb_p)
        h, w = rgb.shape[:2]
        try:
            scale = float(cam.get("depth_scale", self.camera_json.get("depth_scale", 1.0)))
            K = CameraIntrinsics.from_matrix(cam["cam_K"], w, h) if "cam_K" in cam else CameraIntrinsics(
                float(self.camera_json["fx"]), float(self.camera_json["fy"]), float(self.camera_json["cx"]),
                float(self.camera_json["cy"]), w, h)
        except (KeyError, TypeError, ValueError) as e:
            raise CorruptFrameError(f"{cam_p}: image {im_id} needs cam_K (or camera.json fx/fy/cx/cy): {e}") from e
        depth = read_depth_png(depth_p, metres_per_unit=scale * 1e-3)
        require_same_size(rgb_p, rgb, depth_p, depth)
        instances = np.zeros((h, w), np.int32)
        semantic = np.zeros((h, w), np.int32)
        gt_p = d / "scene_gt.json"
        gts = self._scene_json(gt_p).get(im_id, []) if gt_p.exists() else []
        obj_ids = []
        for k, gt in enumerate(gts):
            mask_p = d / "mask_visib" / f"{im}_{k:06d}.png"
            mask = read_label(mask_p) > 0
            require_same_size(rgb_p, rgb, mask_p, mask)
            try:
                obj = int(gt["obj_id"])
            except (KeyError, TypeError, ValueError) as e:
                raise CorruptFrameError(f"{gt_p}: image {im_id} entry {k} has no integer obj_id ({e})") from e
            instances[mask] = k + 1
            semantic[mask] = obj
            obj_ids.append(obj)
        folder = key.split("/")[0]
        meta = {
            "bop_folder": folder,
            "scene_id": int(key.split("/")[1]),
            "im_id": int(im_id),
            "obj_ids": obj_ids,
            "has_labels": bool(gts),
            "partial_annotation": folder == "test" and self.top.name in PARTIAL_ANNOTATION,
            "depth_scale": scale,
            "intrinsics_source": "scene_camera.json" if "cam_K" in cam else "camera.json",
            "files": {"rgb": str(rgb_p), "depth": str(depth_p), "scene_gt": str(gt_p)},
        }
        if gts and all("cam_R_m2c" in g and "cam_t_m2c" in g for g in gts):
            meta["poses"] = [{"R": np.asarray(g["cam_R_m2c"], np.float64).reshape(3, 3),
                              "t_mm": np.asarray(g["cam_t_m2c"], np.float64).reshape(3)} for g in gts]
        return RGBDFrame(rgb, depth, K, instances, semantic, meta)


register_format(
    FormatSpec(
        name="bop",
        detect=detect,
        opener=BOPDataset,
        description="BOP format (lm, lmo, ycbv, ...): <split>/<scene>/{rgb,depth,mask_visib,scene_*.json}",
    )
)

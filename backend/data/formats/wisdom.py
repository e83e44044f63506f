"""Loader for WISDOM (Danielczuk et al. 2019): bin-picking, real PhoXi / Primesense captures and synthetic depth."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from backend.data.dataset import FormatSpec, RGBDDataset, register_format
from backend.data.frame import CameraIntrinsics, RGBDFrame
from backend.data.imageio import read_image, read_json, read_label, read_npy, read_rgb, require_same_size
from backend.errors import CorruptFrameError, DatasetError

__all__ = ["WISDOMDataset", "WISDOM_HIGH_RES_INTRINSICS"]

log = logging.getLogger(__name__)

CAMERAS = ("high-res", "low-res")
# PhoXi values hard-coded by QuBER for wisdom-real/high-res, used when camera_intrinsics.intr is absent.
WISDOM_HIGH_RES_INTRINSICS = CameraIntrinsics(1105.0, 1105.0, 511.5, 384.0, 1032, 772)


def _is_set(d: Path) -> bool:
    return (d / "modal_segmasks").is_dir() and ((d / "depth_ims").is_dir() or (d / "depth_ims_numpy").is_dir())


def detect(root: Path) -> bool:
    """WISDOM when root holds wisdom-real/ or wisdom-sim/, is wisdom-real/, or is one set (modal_segmasks/ + depth)."""
    if (root / "wisdom-real").is_dir() or (root / "wisdom-sim").is_dir():
        return True
    return _is_set(root) or any(_is_set(root / c) for c in CAMERAS)


class WISDOMDataset(RGBDDataset):
    """WISDOM warehouse bin-picking: class-agnostic instance masks, real (RGB-D) and synthetic (depth only).

    Layout: `wisdom/wisdom-real/{high-res,low-res}/` and `wisdom/wisdom-sim/`, each holding `depth_ims/`,
    `depth_ims_numpy/` (float metres), `modal_segmasks/` (0 = background, 1..N instances), real `color_ims/`,
    `segmasks_filled/`, `camera_intrinsics.intr` (autolab JSON `_fx, _fy, _cx, _cy, _width, _height`) and
    `train_indices.npy` / `test_indices.npy`, files named `image_{:06d}`. `root` may be `wisdom/`,
    `wisdom-real/` or one set folder. `camera="high-res"` (PhoXi, default) or `"low-res"` (Primesense) picks the
    real set.

    Depth is `depth_ims_numpy` in metres; without it a 16-bit `depth_ims` PNG is read as millimetres, while an
    8-bit one is only a normalised network input: then depth is all 0 (missing), the normalised image is
    `meta["depth_normalized"]` and `meta["depth_metric"]` is False. Synthetic frames have no colour: `rgb` is
    the `depth_ims` image in grey (`meta["rgb_is_depth"]`). Intrinsics: `camera_intrinsics.intr`, else
    `WISDOM_HIGH_RES_INTRINSICS` scaled to the image, flagged in `meta["intrinsics_source"]`.

    Splits (paper: synthetic train, real test): with both sets present `train` = sim `train_indices`, `val` =
    sim `test_indices`, `test` = real `test_indices`; explicit `sim-train`, `sim-test`, `real-train`,
    `real-test`. With one set only, `train` / `test` are its own index files and `val` is not defined.
    """

    fmt = "wisdom"

    def __init__(self, root: Path, *, split: str | None = None, strict: bool = False, camera: str = "high-res") -> None:
        super().__init__(root, split=split, strict=strict)
        if camera not in CAMERAS:
            raise DatasetError(f"WISDOM camera must be one of {list(CAMERAS)}, got {camera!r}")
        self.camera = camera
        r = self.root
        self.sets: dict[str, Path] = {}
        if (r / "wisdom-real").is_dir() or (r / "wisdom-sim").is_dir():
            if _is_set(r / "wisdom-real" / camera):
                self.sets["real"] = r / "wisdom-real" / camera
            if _is_set(r / "wisdom-sim"):
                self.sets["sim"] = r / "wisdom-sim"
        elif _is_set(r / camera):
            self.sets["real"] = r / camera
        elif _is_set(r):
            self.sets["sim" if "sim" in r.name else "real"] = r
        if not self.sets:
            raise DatasetError(
                f"no WISDOM set under {r} for camera {camera!r}: expected modal_segmasks/ and depth_ims[_numpy]/ "
                "(see datasets/README.md)"
            )
        self._K: dict[Path, tuple[CameraIntrinsics | None, str]] = {}

    @classmethod
    def available_splits(cls) -> tuple[str, ...]:
        return ("train", "val", "test", "sim-train", "sim-test", "real-train", "real-test")

    def _set_ids(self, key: str, which: str | None) -> list[str]:
        d = self.sets[key]
        stems = sorted(p.stem for p in (d / "modal_segmasks").glob("image_*.png"))
        if which is not None:
            idx_p = d / f"{which}_indices.npy"
            if not idx_p.exists():
                raise DatasetError(f"{idx_p} is missing: WISDOM's {which} split of {d.name} is defined by it")
            wanted = {int(i) for i in read_npy(idx_p).reshape(-1)}
            stems = [s for s in stems if int(s.split("_")[-1]) in wanted]
        rel = d.relative_to(self.root).as_posix()
        return [s if rel == "." else f"{rel}/{s}" for s in stems]

    def _frame_ids(self) -> list[str]:
        s = self.split
        if s is None:
            return [i for key in sorted(self.sets) for i in self._set_ids(key, None)]
        if "-" in s:
            key, which = s.split("-", 1)
            if key not in self.sets:
                raise DatasetError(f"split {s!r} needs wisdom-{key} under {self.root}, which is not there")
            return self._set_ids(key, which)
        both = len(self.sets) == 2
        if s == "val":
            if not both:
                raise DatasetError("WISDOM's val split (sim test_indices) needs both wisdom-sim and wisdom-real")
            return self._set_ids("sim", "test")
        only = next(iter(self.sets))
        if s == "train":
            return self._set_ids("sim" if both else only, "train")
        return self._set_ids("real" if both else only, "test")

    def _intrinsics(self, d: Path, w: int, h: int) -> tuple[CameraIntrinsics, str]:
        if d not in self._K:
            p = d / "camera_intrinsics.intr"
            if p.exists():
                j = read_json(p)
                try:
                    K = CameraIntrinsics(float(j["_fx"]), float(j["_fy"]), float(j["_cx"]), float(j["_cy"]),
                                         int(j["_width"]), int(j["_height"]))
                except (KeyError, TypeError, ValueError) as e:
                    raise CorruptFrameError(f"{p}: needs _fx, _fy, _cx, _cy, _width, _height ({e})") from e
                self._K[d] = (K, p.name)
            else:
                self._K[d] = (None, "default")
        K, src = self._K[d]
        if K is None:
            K = WISDOM_HIGH_RES_INTRINSICS
        return (K if (K.width, K.height) == (w, h) else K.scaled(w, h)), src

    def _load(self, frame_id: str) -> RGBDFrame:
        rel, _, stem = frame_id.rpartition("/")
        d = self.root / rel
        label_p = d / "modal_segmasks" / f"{stem}.png"
        instances = read_label(label_p)
        npy_p, png_p, rgb_p = d / "depth_ims_numpy" / f"{stem}.npy", d / "depth_ims" / f"{stem}.png", d / "color_ims" / f"{stem}.png"
        meta: dict = {"set": rel, "depth_metric": True}
        png = read_image(png_p) if png_p.exists() else None
        if npy_p.exists():
            depth = np.squeeze(read_npy(npy_p)).astype(np.float32)
            if depth.ndim != 2:
                raise CorruptFrameError(f"{npy_p}: depth array has shape {depth.shape}, expected HxW")
            depth_src = npy_p
        elif png is not None:
            grey = png if png.ndim == 2 else png[:, :, 0]
            depth_src = png_p
            if grey.dtype == np.uint16:
                depth = grey.astype(np.float32) / 1000.0
            else:
                depth = np.zeros(grey.shape, np.float32)
                meta.update(depth_metric=False, depth_normalized=grey.astype(np.float32) / 255.0)
        else:
            raise CorruptFrameError(f"{npy_p}: file is missing (and so is {png_p}): the frame has no depth")
        require_same_size(label_p, instances, depth_src, depth)
        if rgb_p.exists():
            rgb = read_rgb(rgb_p)
            require_same_size(label_p, instances, rgb_p, rgb)
            meta["rgb_is_depth"] = False
        else:
            if png is None:
                raise CorruptFrameError(f"{rgb_p}: file is missing (and so is {png_p}): nothing to show as image")
            grey = png if png.ndim == 2 else png[:, :, 0]
            grey = (grey >> 8).astype(np.uint8) if grey.dtype == np.uint16 else grey.astype(np.uint8)
            require_same_size(label_p, instances, png_p, grey)
            rgb = np.repeat(grey[:, :, None], 3, axis=2)
            meta["rgb_is_depth"] = True
        h, w = instances.shape
        K, src = self._intrinsics(d, w, h)
        meta["intrinsics_source"] = src
        meta["files"] = {"label": str(label_p), "depth": str(depth_src), "rgb": str(rgb_p if rgb_p.exists() else png_p)}
        return RGBDFrame(rgb, depth, K, instances, None, meta)


register_format(
    FormatSpec(
        name="wisdom",
        detect=detect,
        opener=WISDOMDataset,
        description="WISDOM: wisdom-real/{high-res,low-res} and wisdom-sim with modal_segmasks and index files",
    )
)

"""Loader for OCID (Suchi et al. 2019): `ARID20|ARID10|YCB10/{floor,table}/{bottom,top}/.../seqNN/{rgb,depth,label,pcd}`."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from backend.data.dataset import FormatSpec, RGBDDataset, register_format
from backend.data.frame import CameraIntrinsics, RGBDFrame
from backend.data.imageio import read_depth_png, read_label, read_pcd, read_rgb, require_same_size
from backend.data.pointcloud import fit_intrinsics
from backend.data.splits import SplitConfig, split_by_group
from backend.errors import CorruptFrameError, DatasetError

__all__ = ["OCIDDataset", "OCID_TOP_DIRS", "OCID_DEFAULT_INTRINSICS"]

log = logging.getLogger(__name__)

OCID_TOP_DIRS = ("ARID20", "ARID10", "YCB10")
# Used only when a sequence has no readable organized .pcd to fit K from: the nominal 640x480 intrinsics of the
# PrimeSense/ASUS Xtion class of sensor OCID was recorded with (no official value is published).
OCID_DEFAULT_INTRINSICS = CameraIntrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)
OCID_SPLIT = SplitConfig(train=0.70, val=0.15, test=0.15, seed=0)


def _find_top(root: Path) -> tuple[Path, tuple[str, ...]]:
    """The OCID dataset folder (parent of ARID20/ARID10/YCB10) and root's path parts below it."""
    root = root.resolve()
    parts = root.parts
    for i in range(len(parts) - 1, -1, -1):
        if parts[i] in OCID_TOP_DIRS:
            return Path(*parts[:i]), parts[i:]
    return root, ()


def detect(root: Path) -> bool:
    """OCID when root holds ARID20/ARID10/YCB10, or lies inside one of them."""
    if any((root / d).is_dir() for d in OCID_TOP_DIRS):
        return True
    return any(p in OCID_TOP_DIRS for p in root.resolve().parts)


def _sequences(top: Path) -> list[Path]:
    """Every sequence folder (one holding rgb/) under top, sorted."""
    seqs = []
    for d in OCID_TOP_DIRS:
        base = top / d
        if not base.is_dir():
            continue
        for dirpath, dirnames, _ in os.walk(base):
            if "rgb" in dirnames:
                seqs.append(Path(dirpath))
                dirnames[:] = []
            else:
                dirnames.sort()
    return sorted(seqs)


class OCIDDataset(RGBDDataset):
    """OCID: cluttered table-top and floor scenes, class-agnostic instance labels.

    Layout: `<top>/{ARID20,ARID10,YCB10}/{floor,table}/{bottom,top}/[<category>/]seqNN/{rgb,depth,label,pcd}/<name>.png|.pcd`.
    `root` may be the OCID top folder or any sub-tree of it (e.g. `<top>/ARID20/floor`), which selects that
    subset. RGB 640x480 PNG; depth uint16 PNG in millimetres (0 = missing) -> metres; labels 0 = unlabelled,
    1 = floor, 2 = table (table scenes only), objects above: both backgrounds map to 0 and objects are
    renumbered 1..N by subtracting the background count (as UOIS does). Intrinsics are fitted by least squares
    to the sequence's organized .pcd (first readable one, cached); without one, `OCID_DEFAULT_INTRINSICS`.

    Splits (OCID has no official split; paper's protocol): `train`/`val`/`test` = 70/15/15 by sequence,
    shuffled with seed 0 over all sequences of the whole OCID top folder, so a sequence's split does not depend
    on which sub-tree was opened; `test-floor` = the test sequences of `floor` scenes (the paper's evaluation
    subset); `floor` / `table` = every frame of that scene type.
    """

    fmt = "ocid"

    def __init__(self, root: Path, *, split: str | None = None, strict: bool = False) -> None:
        super().__init__(root, split=split, strict=strict)
        if not self.root.is_dir():
            raise DatasetError(f"OCID root {self.root} is not a directory")
        self.top, self._root_parts = _find_top(self.root)
        self._K_cache: dict[Path, tuple[CameraIntrinsics, str]] = {}

    @classmethod
    def available_splits(cls) -> tuple[str, ...]:
        return ("train", "val", "test", "test-floor", "floor", "table")

    # -- frame listing -------------------------------------------------------------------------------------
    def _seq_key(self, seq: Path) -> str:
        return seq.resolve().relative_to(self.top).as_posix()

    def _frame_ids(self) -> list[str]:
        all_seqs = _sequences(self.top)
        prefix = "/".join(self._root_parts)
        mine = [s for s in all_seqs if not prefix or (self._seq_key(s) + "/").startswith(prefix + "/")]
        if not mine:
            raise DatasetError(
                f"no OCID sequences (folders holding rgb/) under {self.root}; expected "
                "ARID20|ARID10|YCB10/{floor,table}/{bottom,top}/.../seqNN/rgb/*.png (see datasets/README.md)"
            )
        ids = []
        for seq in mine:
            key = self._seq_key(seq)
            ids += [f"{key}/{p.stem}" for p in sorted((seq / "rgb").glob("*.png"))]
        if self.split in (None, "floor", "table"):
            return [i for i in ids if self.split is None or self.split in i.split("/")[1:3]]
        seq_keys = [self._seq_key(s) for s in all_seqs]
        parts = split_by_group(seq_keys, lambda k: k, config=OCID_SPLIT)
        name = "test" if self.split == "test-floor" else self.split
        chosen = set(parts[name])
        ids = [i for i in ids if i.rsplit("/", 1)[0] in chosen]
        if self.split == "test-floor":
            ids = [i for i in ids if "floor" in i.split("/")[1:3]]
        return ids

    # -- loading -------------------------------------------------------------------------------------------
    def _intrinsics(self, seq: Path, width: int, height: int) -> tuple[CameraIntrinsics, str]:
        if seq not in self._K_cache:
            K, source = None, "default"
            for pcd in sorted((seq / "pcd").glob("*.pcd"))[:3]:
                try:
                    xyz, w, h = read_pcd(pcd)
                    K, rms = fit_intrinsics(xyz, w, h)
                    source = f"fit to {pcd.name} (rms {rms:.3f} px)"
                    break
                except (CorruptFrameError, ValueError) as e:
                    log.warning("OCID: cannot fit intrinsics to %s: %s", pcd, e)
            self._K_cache[seq] = (K or OCID_DEFAULT_INTRINSICS, source)
        K, source = self._K_cache[seq]
        if (K.width, K.height) != (width, height):
            K = K.scaled(width, height)
        return K, source

    def _load(self, frame_id: str) -> RGBDFrame:
        seq_key, stem = frame_id.rsplit("/", 1)
        seq = self.top / seq_key
        rgb_p, depth_p, label_p = seq / "rgb" / f"{stem}.png", seq / "depth" / f"{stem}.png", seq / "label" / f"{stem}.png"
        rgb = read_rgb(rgb_p)
        depth = read_depth_png(depth_p, metres_per_unit=1e-3)
        require_same_size(rgb_p, rgb, depth_p, depth)
        subset = "table" if "table" in seq_key.split("/")[1:3] else "floor"
        if label_p.exists():
            raw = read_label(label_p)
            require_same_size(rgb_p, rgb, label_p, raw)
            n_bg = 2 if subset == "table" else 1
            instances = np.where(raw > n_bg, raw - n_bg, 0).astype(np.int32)
        else:
            raw, instances = None, np.zeros(depth.shape, np.int32)
        K, source = self._intrinsics(seq, rgb.shape[1], rgb.shape[0])
        meta = {
            "sequence": seq_key,
            "subset": subset,
            "intrinsics_source": source,
            "files": {"rgb": str(rgb_p), "depth": str(depth_p), "label": str(label_p)},
            "has_labels": raw is not None,
        }
        return RGBDFrame(rgb=rgb, depth=depth, intrinsics=K, instances=instances, semantic=None, meta=meta)


register_format(
    FormatSpec(
        name="ocid",
        detect=detect,
        opener=OCIDDataset,
        description="OCID: ARID20/ARID10/YCB10 {floor,table} sequences with rgb/depth/label/pcd",
    )
)

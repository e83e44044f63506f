"""Write rendered frames to disk in the repsam, OCID or BOP layout (every file written atomically).

Each writer works unit by unit (one scene with its frames) so that worker processes can write in parallel;
`finalize` then writes the dataset-level files (metadata.json last, which marks the dataset complete).
The OCID and BOP trees follow /work/shared/DATASETS.md sections 1 and 6.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import trimesh

from backend.atomic import atomic_write_bytes
from backend.data.formats.repsam import DEPTH_SCALE, FRAME_FILES, frame_id
from backend.data.frame import RGBDFrame

__all__ = ["write_bytes", "write_json", "write_png", "jsonable", "contiguous_splits", "RepsamWriter", "OcidWriter",
           "BopWriter", "WRITERS", "organized_pcd"]


def write_bytes(path: Path, data: bytes) -> None:
    """Write `data` to `path` atomically (temp file in the same folder, then rename)."""
    atomic_write_bytes(path, data, mode=0o644)  # readable by all: datasets are meant to be shared


def write_json(path: Path, obj: Any) -> None:
    write_bytes(path, (json.dumps(obj, indent=1, sort_keys=True) + "\n").encode())


# zlib's run-length strategy on the "sub" filter (left-neighbour differences): 3x faster than the default
# (level 3, adaptive filters) and about as small on these images (noisy RGB, 16-bit depth, label maps).
_PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]
if hasattr(cv2, "IMWRITE_PNG_FILTER"):  # OpenCV >= 4.10
    _PNG_PARAMS += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]


def write_png(path: Path, img: np.ndarray) -> None:
    """Atomic PNG: uint8 HxWx3 (RGB, converted for cv2) or uint8 / uint16 HxW."""
    if img.ndim == 3:
        img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", img, _PNG_PARAMS)
    if not ok:
        raise OSError(f"could not encode {path} as PNG")
    write_bytes(path, buf.tobytes())


def _mm(depth_m: np.ndarray) -> np.ndarray:
    return np.clip(np.round(depth_m * DEPTH_SCALE), 0, 65535).astype(np.uint16)


def jsonable(meta: dict[str, Any]) -> dict[str, Any]:
    """The JSON-serialisable part of a frame's meta: scalars, strings, lists, dicts, small arrays (<= 16 values).
    Per-pixel arrays (depth_gt, normals, masks) are left out: they are written as images."""
    def conv(v: Any) -> Any:
        if isinstance(v, (str, bool, int, float)) or v is None:
            return v
        if isinstance(v, np.generic):
            return v.item()
        if isinstance(v, np.ndarray):
            return v.tolist() if v.size <= 16 else _SKIP
        if isinstance(v, dict):
            out = {str(k): conv(x) for k, x in v.items()}
            return {k: x for k, x in out.items() if x is not _SKIP}
        if isinstance(v, (list, tuple)):
            items = [conv(x) for x in v]
            return _SKIP if any(x is _SKIP for x in items) else items
        return _SKIP

    out = conv(meta)
    return out if isinstance(out, dict) else {}


_SKIP = object()


def contiguous_splits(unit_sizes: list[int], *, fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)) -> dict[str, list[int]]:
    """Frame indices of train / val / test as contiguous blocks. With 3 or more units (scenes, sequences)
    whole units go to one split (a sequence is never split); with fewer, the frames are cut in blocks."""
    starts = np.cumsum([0] + list(unit_sizes))
    n_units, n = len(unit_sizes), int(starts[-1])
    if n_units >= 3:
        cut1 = max(1, int(round(fractions[0] * n_units)))
        cut1 = min(cut1, n_units - 2)
        cut2 = min(max(cut1 + 1, int(round((fractions[0] + fractions[1]) * n_units))), n_units - 1)
        bounds = [0, int(starts[cut1]), int(starts[cut2]), n]
    elif n >= 3:
        c1 = min(max(1, int(round(fractions[0] * n))), n - 2)
        c2 = min(max(c1 + 1, int(round((fractions[0] + fractions[1]) * n))), n - 1)
        bounds = [0, c1, c2, n]
    else:
        bounds = [0, n, n, n]
    return {name: list(range(bounds[i], bounds[i + 1])) for i, name in enumerate(("train", "val", "test"))}


class RepsamWriter:
    """The project's own layout (documented in `backend.data.formats.repsam`)."""

    layout = "repsam"

    def __init__(self, root: Path) -> None:
        self.root = Path(root)

    def write_unit(self, unit: int, frames: list[RGBDFrame], first_index: int, scene_info: dict[str, Any]) -> dict[str, Any]:
        ids = []
        for j, frame in enumerate(frames):
            fid = frame_id(first_index + j)
            fdir = self.root / "frames" / fid
            write_png(fdir / FRAME_FILES["rgb"], frame.rgb)
            write_png(fdir / FRAME_FILES["depth"], _mm(frame.depth))
            write_png(fdir / FRAME_FILES["instances"], frame.instances.astype(np.uint16))
            if frame.semantic is not None:
                write_png(fdir / FRAME_FILES["semantic"], frame.semantic.astype(np.uint16))
            tmask = frame.meta.get("transparent_mask")
            if tmask is not None and np.any(tmask):
                write_png(fdir / FRAME_FILES["depth_gt"], _mm(frame.meta["depth_gt"]))
            meta = jsonable({k: v for k, v in frame.meta.items() if k not in ("background_labels",)})
            meta["intrinsics"] = frame.intrinsics.to_dict()
            meta.update(sequence=unit, step=j)
            write_json(fdir / FRAME_FILES["meta"], meta)
            ids.append(fid)
        return {"unit": unit, "ids": ids}

    def finalize(self, records: list[dict[str, Any]], metadata: dict[str, Any], *,
                 fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)) -> None:
        records = sorted(records, key=lambda r: r["unit"])
        ids = [i for r in records for i in r["ids"]]
        splits = contiguous_splits([len(r["ids"]) for r in records], fractions=fractions)
        write_json(self.root / "splits.json", {k: [ids[i] for i in v] for k, v in splits.items()})
        write_json(self.root / "metadata.json", {**metadata, "format": "repsam", "format_version": 1})


def _elevation_deg(pose: np.ndarray) -> float:
    return float(np.degrees(np.arcsin(np.clip(-pose[2, 2], -1, 1))))


def organized_pcd(frame: RGBDFrame, label: np.ndarray) -> bytes:
    """Binary organized PCD (x y z rgb label, camera frame, metres, NaN where depth is missing), as OCID ships."""
    k = frame.intrinsics
    h, w = frame.depth.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    z = np.where(frame.depth > 0, frame.depth, np.nan).astype(np.float32)
    rgb = frame.rgb.astype(np.uint32)
    packed = ((rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]).view(np.float32)
    rec = np.empty((h, w), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<f4"), ("label", "<u4")])
    rec["x"], rec["y"], rec["z"] = (u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z
    rec["rgb"], rec["label"] = packed, label.astype(np.uint32)
    header = (f"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z rgb label\nSIZE 4 4 4 4 4\n"
              f"TYPE F F F F U\nCOUNT 1 1 1 1 1\nWIDTH {w}\nHEIGHT {h}\nVIEWPOINT 0 0 0 1 0 0 0\n"
              f"POINTS {w * h}\nDATA binary\n")
    return header.encode() + rec.tobytes()


class OcidWriter:
    """OCID's tree: <root>/ARID20/{table,floor}/{top,bottom}/seqNN/{rgb,depth,label}/result_<stamp>.png.
    Labels: 0 = no depth return, 1 = floor / background, 2 = table, objects 3.. on tables and 2.. on floors.
    The first frame of each sequence also gets its organized point cloud in pcd/."""

    layout = "ocid"

    def __init__(self, root: Path) -> None:
        self.root = Path(root)

    def write_unit(self, unit: int, frames: list[RGBDFrame], first_index: int, scene_info: dict[str, Any]) -> dict[str, Any]:
        place = "floor" if scene_info.get("support") == "floor" else "table"
        view = "top" if _elevation_deg(np.asarray(frames[0].meta["camera_pose"])) >= 50.0 else "bottom"
        seq = self.root / "ARID20" / place / view / f"seq{unit + 1:02d}"
        names = []
        for j, frame in enumerate(frames):
            s = first_index + j
            name = f"result_2020-01-01-{(s // 3600) % 24:02d}-{(s // 60) % 60:02d}-{s % 60:02d}.png"
            offset = 2 if place == "table" else 1
            label = np.where(frame.instances > 0, frame.instances + offset, frame.meta["background_labels"])
            if place == "floor":
                label = np.where(label == 2, 1, label)
            label = label.astype(np.uint8 if label.max() < 256 else np.uint16)
            write_png(seq / "rgb" / name, frame.rgb)
            write_png(seq / "depth" / name, _mm(frame.depth))
            write_png(seq / "label" / name, label)
            if j == 0:  # one organized cloud per sequence: the OCID loader fits the intrinsics to it
                write_bytes(seq / "pcd" / name.replace(".png", ".pcd"), organized_pcd(frame, label))
            names.append(str((seq / "rgb" / name).relative_to(self.root)))
        return {"unit": unit, "ids": names}

    def finalize(self, records: list[dict[str, Any]], metadata: dict[str, Any]) -> None:
        records = sorted(records, key=lambda r: r["unit"])
        write_json(self.root / "metadata.json", {**metadata, "format": "ocid",
                                                 "frames": [i for r in records for i in r["ids"]]})


def _bbox(mask: np.ndarray) -> list[int]:
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return [-1, -1, -1, -1]
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)]


class BopWriter:
    """BOP's tree: camera.json, models/obj_XXXXXX.ply (mm) + models_info.json, and
    test/<scene:06d>/{rgb,depth,mask,mask_visib}/ with scene_camera.json, scene_gt.json, scene_gt_info.json."""

    layout = "bop"

    def __init__(self, root: Path, library: list[tuple[str, trimesh.Trimesh, Any]] | None = None) -> None:
        self.root = Path(root)
        self.library = library or []

    def write_unit(self, unit: int, frames: list[RGBDFrame], first_index: int, scene_info: dict[str, Any]) -> dict[str, Any]:
        sdir = self.root / "test" / f"{unit + 1:06d}"
        cams, gts, infos, targets = {}, {}, {}, []
        for im, frame in enumerate(frames):
            name = f"{im:06d}"
            write_png(sdir / "rgb" / f"{name}.png", frame.rgb)
            write_png(sdir / "depth" / f"{name}.png", _mm(frame.depth))
            cam_pose = np.asarray(frame.meta["camera_pose"])
            w2c = np.linalg.inv(cam_pose)
            cams[str(im)] = {"cam_K": frame.intrinsics.K.ravel().tolist(), "depth_scale": 1.0,
                             "cam_R_w2c": w2c[:3, :3].ravel().tolist(), "cam_t_w2c": (w2c[:3, 3] * 1000).tolist()}
            gt_list, info_list = [], []
            full = frame.meta.get("full_masks", {})
            for gt_id, obj in enumerate(frame.meta["objects"]):
                m2c = w2c @ np.asarray(obj["pose"])
                gt_list.append({"cam_R_m2c": m2c[:3, :3].ravel().tolist(), "cam_t_m2c": (m2c[:3, 3] * 1000).tolist(),
                                "obj_id": int(obj["model_id"])})
                visib = frame.instances == obj["instance_id"]
                mask_all = full.get(obj["instance_id"], visib) | visib
                write_png(sdir / "mask" / f"{name}_{gt_id:06d}.png", (mask_all * 255).astype(np.uint8))
                write_png(sdir / "mask_visib" / f"{name}_{gt_id:06d}.png", (visib * 255).astype(np.uint8))
                n_all, n_vis = int(mask_all.sum()), int(visib.sum())
                info_list.append({"bbox_obj": _bbox(mask_all), "bbox_visib": _bbox(visib), "px_count_all": n_all,
                                  "px_count_valid": int((mask_all & (frame.depth > 0)).sum()), "px_count_visib": n_vis,
                                  "visib_fract": float(n_vis / n_all) if n_all else 0.0})
            gts[str(im)], infos[str(im)] = gt_list, info_list
            for obj_id in sorted({g["obj_id"] for g in gt_list}):
                targets.append({"im_id": im, "inst_count": sum(g["obj_id"] == obj_id for g in gt_list),
                                "obj_id": obj_id, "scene_id": unit + 1})
        write_json(sdir / "scene_camera.json", cams)
        write_json(sdir / "scene_gt.json", gts)
        write_json(sdir / "scene_gt_info.json", infos)
        return {"unit": unit, "ids": [f"{unit + 1:06d}/{im:06d}" for im in range(len(frames))], "targets": targets}

    def finalize(self, records: list[dict[str, Any]], metadata: dict[str, Any]) -> None:
        records = sorted(records, key=lambda r: r["unit"])
        k = metadata["intrinsics"]
        write_json(self.root / "camera.json", {"cx": k["cx"], "cy": k["cy"], "depth_scale": 1.0, "fx": k["fx"],
                                               "fy": k["fy"], "height": k["height"], "width": k["width"]})
        info = {}
        for i, (family, mesh, _mat) in enumerate(self.library, start=1):
            mm = mesh.copy()
            mm.apply_scale(1000.0)
            write_bytes(self.root / "models" / f"obj_{i:06d}.ply", trimesh.exchange.ply.export_ply(mm, encoding="binary"))
            lo, size = mm.bounds[0], mm.extents
            hull = mm.convex_hull.vertices
            diameter = float(np.max(np.linalg.norm(hull[:, None] - hull[None], axis=-1)))
            info[str(i)] = {"diameter": diameter, "min_x": float(lo[0]), "min_y": float(lo[1]), "min_z": float(lo[2]),
                            "size_x": float(size[0]), "size_y": float(size[1]), "size_z": float(size[2]),
                            "family": family}
        write_json(self.root / "models" / "models_info.json", info)
        write_json(self.root / "test_targets_bop19.json", [t for r in records for t in r.get("targets", [])])
        write_json(self.root / "metadata.json", {**metadata, "format": "bop",
                                                 "frames": [i for r in records for i in r["ids"]]})


WRITERS = {"repsam": RepsamWriter, "ocid": OcidWriter, "bop": BopWriter}

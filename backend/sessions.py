"""Annotation sessions: masks a person accepted in the studio, saved, loaded and exported.

Layout of a session (all writes atomic: temp file + rename, so a crash never leaves half a file)::

    <root>/<name>/session.json        version, name, created/updated, categories, annotations (with COCO RLE)
    <root>/<name>/masks/<id>.png      each annotation's mask, uint8 0/255, full frame resolution

`<root>` is `<workspace>/annotations` in the studio. An annotation refers to its frame by the dataset path the
engine opened (relative to the data root where possible) and the frame's index and id, so the session holds no
copy of the images; `export` writes a self-contained copy (COCO JSON + PNG instance masks, and the RGB-D frames
when given a frame loader) that a fine-tune job can train on.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pycocotools import mask as mask_utils

from backend.data.imageio import read_image, write_json, write_png
from backend.errors import RepSAMError

__all__ = ["SESSION_VERSION", "Annotation", "AnnotationSession", "SessionError", "list_sessions", "encode_rle",
           "decode_rle"]

SESSION_VERSION = 1
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")


class SessionError(RepSAMError):
    """A session name, file or annotation is not usable as asked."""


def encode_rle(mask: np.ndarray) -> dict[str, Any]:
    """COCO RLE of a bool[H, W] mask: {"size": [H, W], "counts": str}."""
    rle = mask_utils.encode(np.asfortranarray(np.asarray(mask, dtype=np.uint8)))
    return {"size": [int(rle["size"][0]), int(rle["size"][1])], "counts": rle["counts"].decode("ascii")}


MAX_MASK_PIXELS = 1 << 26  # 64 Mpx: beyond any RGB-D camera; a larger RLE would allocate before failing


def decode_rle(rle: dict[str, Any]) -> np.ndarray:
    """bool[H, W] mask of a COCO RLE (counts as str or bytes).

    Raises:
        SessionError: not an RLE, or a size that is not [H, W] with 1 <= H*W <= MAX_MASK_PIXELS (checked before
            anything is allocated).
    """
    size = rle.get("size") if isinstance(rle, dict) else None
    if not (isinstance(size, (list, tuple)) and len(size) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in size)
            and size[0] * size[1] <= MAX_MASK_PIXELS and isinstance(rle.get("counts"), (str, bytes))):
        raise SessionError(f"not a COCO RLE of at most {MAX_MASK_PIXELS} pixels: size "
                           f"{size if isinstance(size, (list, tuple)) else type(size).__name__}"[:200])
    counts = rle["counts"]
    r = {"size": list(rle["size"]), "counts": counts.encode("ascii") if isinstance(counts, str) else counts}
    return mask_utils.decode(r).astype(bool)


def _finite(v: Any) -> float:
    """A finite float (UNIX time) or ValueError/TypeError."""
    x = float(v) if not isinstance(v, (bool, str)) else float("nan")
    if not math.isfinite(x):
        raise ValueError(repr(v)[:40])
    return x


def _check_name(name: str) -> str:
    if not isinstance(name, str) or not _NAME.match(name):
        raise SessionError(
            f"session name {name!r} is not usable: use 1-64 letters, digits, '.', '_' or '-', starting with a "
            "letter or digit (it becomes a folder name)"
        )
    return name


ANNOTATION_STATES = ("accepted", "propagated")


@dataclass
class Annotation:
    """One accepted mask.

    Args:
        id: unique within the session (1, 2, ...).
        dataset: the dataset path the frame came from (as the engine opened it, data-root relative if possible).
        frame_index: index of the frame in that dataset; frame_id: the loader's stable frame id.
        label: class label typed by the person (becomes a COCO category).
        mask: bool[H, W] at the frame's full resolution.
        model: which model proposed the mask ('' = drawn by hand); score: its predicted IoU.
        iou: IoU against the frame's ground truth when it had labels (else None).
        status: `accepted` (a person's word on it) or `propagated` (carried through a sequence, not yet looked at;
            accepting its frame promotes it); obj: the object it belongs to within a sequence (None: not one).
        prompt: the prompt that produced it ({"points", "labels", "box"} in pixels), for provenance.
        created: UNIX seconds.
    """

    id: int
    dataset: str
    frame_index: int
    frame_id: str
    label: str
    mask: np.ndarray
    model: str = ""
    score: float | None = None
    iou: float | None = None
    prompt: dict[str, Any] | None = None
    created: float = field(default_factory=time.time)
    status: str = "accepted"
    obj: int | None = None

    def __post_init__(self) -> None:
        if self.status not in ANNOTATION_STATES:
            raise SessionError(f"annotation status must be one of {ANNOTATION_STATES}, got {self.status!r}")
        m = np.asarray(self.mask)
        if m.ndim != 2:
            raise SessionError(f"annotation mask must be 2-D [H, W], got shape {m.shape}")
        if not m.any():
            raise SessionError("the mask is empty: segment something before accepting it")
        self.mask = m.astype(bool)
        if not str(self.label).strip():
            raise SessionError("an annotation needs a class label: type one before accepting the mask")
        self.label = str(self.label).strip()

    @property
    def bbox_xywh(self) -> list[float]:
        ys, xs = np.nonzero(self.mask)
        return [float(xs.min()), float(ys.min()), float(xs.max() - xs.min() + 1), float(ys.max() - ys.min() + 1)]

    @property
    def area(self) -> int:
        return int(self.mask.sum())

    @property
    def image_key(self) -> tuple[str, int]:
        return (self.dataset, int(self.frame_index))

    def to_dict(self) -> dict[str, Any]:
        """JSON form (the mask as COCO RLE)."""
        return {"id": self.id, "dataset": self.dataset, "frame_index": int(self.frame_index),
                "frame_id": self.frame_id, "label": self.label, "model": self.model, "score": self.score,
                "iou": self.iou, "prompt": self.prompt, "created": self.created, "area": self.area,
                "bbox": self.bbox_xywh, "rle": encode_rle(self.mask), "status": self.status, "obj": self.obj}

    @classmethod
    def from_dict(cls, d: dict[str, Any], *, mask: np.ndarray | None = None) -> "Annotation":
        if mask is None:
            if "rle" not in d:
                raise SessionError(f"annotation {d.get('id')} has neither an RLE nor a mask PNG")
            mask = decode_rle(d["rle"])
        return cls(id=int(d["id"]), dataset=str(d["dataset"]), frame_index=int(d["frame_index"]),
                   frame_id=str(d.get("frame_id", "")), label=str(d["label"]), mask=mask, model=d.get("model", ""),
                   score=d.get("score"), iou=d.get("iou"), prompt=d.get("prompt"), created=float(d.get("created", 0)),
                   status=str(d.get("status", "accepted")), obj=None if d.get("obj") is None else int(d["obj"]))


def list_sessions(root: str | Path) -> list[str]:
    """Names of the sessions saved under `root` (folders holding a session.json), sorted."""
    root = Path(root)
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if (p / "session.json").is_file())


class AnnotationSession:
    """A named, autosaving set of annotations under `root/name`.

    Thread-safe (one studio tab edits it from viser's callback threads).

    Args:
        root: folder holding sessions (the studio uses <workspace>/annotations).
        name: the session's folder name.
        autosave: save after every add/remove.
    """

    def __init__(self, root: str | Path, name: str, *, autosave: bool = True) -> None:
        self.root = Path(root)
        self.name = _check_name(name)
        self.autosave = autosave
        self.created = time.time()
        self.updated = self.created
        self.annotations: list[Annotation] = []
        self.todo: list[dict[str, Any]] = []  # frames to annotate next: {"dataset", "frame_id", "note", "done"}
        self._lock = threading.RLock()
        self._written: set[int] = set()  # ids whose mask PNG is on disk

    @property
    def path(self) -> Path:
        return self.root / self.name

    @property
    def categories(self) -> list[str]:
        """Class labels in first-use order (COCO category ids are 1 + position)."""
        seen: dict[str, None] = {}
        for a in self.annotations:
            seen.setdefault(a.label, None)
        return list(seen)

    def __len__(self) -> int:
        return len(self.annotations)

    # -- editing ------------------------------------------------------------------------------------------
    def add(self, mask: np.ndarray, *, dataset: str, frame_index: int, frame_id: str = "", label: str,
            model: str = "", score: float | None = None, iou: float | None = None,
            prompt: dict[str, Any] | None = None, status: str = "accepted", obj: int | None = None) -> Annotation:
        """Accept a mask (bool[H, W]) for a frame; returns the new annotation (saved when autosave is on).

        With `obj` (an object of a sequence), an earlier annotation of the same object on the same frame is
        replaced (a propagation run again, or a correction), so a frame holds one mask per object."""
        with self._lock:
            next_id = 1 + max((a.id for a in self.annotations), default=0)
            ann = Annotation(next_id, str(dataset), int(frame_index), str(frame_id), label, mask, model,
                             None if score is None else float(score), None if iou is None else float(iou), prompt,
                             status=status, obj=None if obj is None else int(obj))
            if obj is not None:
                for old in [a for a in self.annotations if a.obj == ann.obj and a.image_key == ann.image_key]:
                    self.annotations.remove(old)
                    (self.path / "masks" / f"{old.id}.png").unlink(missing_ok=True)
                    self._written.discard(old.id)
            self.annotations.append(ann)
            self.updated = time.time()
            if self.autosave:
                self.save()
            return ann

    def remove(self, ann_id: int) -> None:
        """Delete an annotation by id (`SessionError` when there is none)."""
        with self._lock:
            keep = [a for a in self.annotations if a.id != ann_id]
            if len(keep) == len(self.annotations):
                raise SessionError(f"session {self.name!r} has no annotation {ann_id}")
            self.annotations = keep
            self.updated = time.time()
            (self.path / "masks" / f"{ann_id}.png").unlink(missing_ok=True)
            self._written.discard(ann_id)
            if self.autosave:
                self.save()

    def add_todo(self, *, dataset: str, frame_id: str, note: str = "") -> None:
        """Put a frame on the to-annotate list (once: a frame already listed keeps its first note)."""
        with self._lock:
            if any(t["dataset"] == str(dataset) and t["frame_id"] == str(frame_id) for t in self.todo):
                return
            self.todo.append({"dataset": str(dataset), "frame_id": str(frame_id), "note": note, "done": False})
            self.updated = time.time()
            if self.autosave:
                self.save()

    def promote(self, dataset: str, frame_index: int) -> list[int]:
        """Accept every propagated annotation of a frame (a person looked at it); returns their ids."""
        with self._lock:
            ids = [a.id for a in self.annotations
                   if a.image_key == (str(dataset), int(frame_index)) and a.status == "propagated"]
            for a in self.annotations:
                if a.id in ids:
                    a.status = "accepted"
            if ids:
                self.updated = time.time()
                if self.autosave:
                    self.save()
            return ids

    def for_frame(self, dataset: str, frame_index: int) -> list[Annotation]:
        with self._lock:
            return [a for a in self.annotations if a.image_key == (str(dataset), int(frame_index))]

    # -- persistence --------------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        with self._lock:
            return {"version": SESSION_VERSION, "name": self.name, "created": self.created, "updated": self.updated,
                    "categories": self.categories, "annotations": [a.to_dict() for a in self.annotations],
                    "todo": [dict(t) for t in self.todo]}

    def save(self) -> Path:
        """Write the mask PNGs not yet on disk, then session.json (atomically); returns session.json's path."""
        with self._lock:
            for a in self.annotations:
                if a.id not in self._written:
                    write_png(self.path / "masks" / f"{a.id}.png", a.mask.astype(np.uint8) * 255)
                    self._written.add(a.id)
            return write_json(self.path / "session.json", self.to_dict())

    @classmethod
    def load(cls, root: str | Path, name: str, *, autosave: bool = True) -> "AnnotationSession":
        """Read `root/name/session.json` (masks from their RLE; the PNG when an RLE is missing)."""
        s = cls(root, name, autosave=autosave)
        f = s.path / "session.json"
        if not f.is_file():
            known = ", ".join(list_sessions(root)) or "none yet"
            raise SessionError(f"no session {name!r} under {Path(root)} (sessions there: {known})")
        try:
            d = json.loads(f.read_bytes().decode("utf-8"))
        except (OSError, ValueError) as e:  # JSON and UTF-8 errors are ValueErrors
            raise SessionError(f"{f} is not a readable session file ({e}); restore it or start a new session") from e
        if not isinstance(d, dict):
            raise SessionError(f"{f} holds a JSON {type(d).__name__}, not a session; restore it or start a new one")
        if d.get("version") != SESSION_VERSION:
            raise SessionError(f"{f} has session version {d.get('version')!r}; this studio reads {SESSION_VERSION}")
        todo, anns = d.get("todo", []), d.get("annotations", [])
        if not (isinstance(todo, list) and all(isinstance(t, dict) for t in todo)):
            raise SessionError(f"{f}: todo must be a list of objects, got {str(todo)[:80]!r}")
        if not (isinstance(anns, list) and all(isinstance(a, dict) for a in anns)):
            raise SessionError(f"{f}: annotations must be a list of objects, got {str(anns)[:80]!r}")
        s.todo = [dict(t) for t in todo]
        try:
            s.created = _finite(d.get("created", s.created))
            s.updated = _finite(d.get("updated", s.created))
        except (TypeError, ValueError) as e:
            raise SessionError(f"{f}: created/updated must be UNIX times, got {e}") from None
        for i, ad in enumerate(anns):
            ann_id = ad.get("id")
            if not (isinstance(ann_id, int) and not isinstance(ann_id, bool) and 0 <= ann_id < 2**53):
                # checked before any file is opened: the id names masks/<id>.png
                raise SessionError(f"{f}: annotation {i} has id {str(ann_id)[:60]!r}, not an integer >= 0")
            png = s.path / "masks" / f"{ann_id}.png"
            try:
                mask = None if "rle" in ad else read_image(png) > 0
                s.annotations.append(Annotation.from_dict(ad, mask=mask))
            except SessionError as e:
                raise SessionError(f"{f}: annotation {i} (id {ann_id}): {e}") from None
            except (RepSAMError, KeyError, TypeError, ValueError, OverflowError, AttributeError) as e:
                raise SessionError(f"{f}: annotation {i} (id {ann_id}) is damaged ({type(e).__name__}: {e}); "
                                   "restore the file or remove that annotation") from None
            if png.is_file():
                s._written.add(ann_id)
        return s

    @classmethod
    def open_or_create(cls, root: str | Path, name: str, *, autosave: bool = True) -> "AnnotationSession":
        """Load `name` when it exists under `root`, else start it empty."""
        if (Path(root) / _check_name(name) / "session.json").is_file():
            return cls.load(root, name, autosave=autosave)
        return cls(root, name, autosave=autosave)

    # -- export -------------------------------------------------------------------------------------------
    def images(self) -> list[tuple[str, int, str, tuple[int, int]]]:
        """Distinct frames annotated, in first-use order: (dataset, frame_index, frame_id, (H, W))."""
        out: dict[tuple[str, int], tuple[str, int, str, tuple[int, int]]] = {}
        with self._lock:
            for a in self.annotations:
                out.setdefault(a.image_key, (a.dataset, a.frame_index, a.frame_id, a.mask.shape))
        return list(out.values())

    def coco(self, *, file_names: dict[tuple[str, int], str] | None = None) -> dict[str, Any]:
        """The session as a COCO instance-segmentation dict (RLE segmentations, XYWH boxes)."""
        with self._lock:
            cats = self.categories
            cat_id = {c: i + 1 for i, c in enumerate(cats)}
            images, image_id = [], {}
            for i, (ds, idx, fid, (h, w)) in enumerate(self.images(), start=1):
                image_id[(ds, idx)] = i
                name = (file_names or {}).get((ds, idx)) or f"{ds}/{fid or idx}"
                images.append({"id": i, "file_name": name, "width": int(w), "height": int(h),
                               "dataset": ds, "frame_index": idx, "frame_id": fid})
            anns = []
            for a in self.annotations:
                anns.append({"id": a.id, "image_id": image_id[a.image_key], "category_id": cat_id[a.label],
                             "segmentation": encode_rle(a.mask), "area": float(a.area), "bbox": a.bbox_xywh,
                             "iscrowd": 0, "score": a.score, "model": a.model})
            return {"info": {"description": f"RepSAM Studio annotation session {self.name}",
                             "version": SESSION_VERSION, "date_created": time.strftime("%Y-%m-%d %H:%M:%S")},
                    "images": images, "annotations": anns,
                    "categories": [{"id": cat_id[c], "name": c, "supercategory": "object"} for c in cats]}

    def export(self, out_dir: str | Path, *, frame_loader: Callable[[str, int], Any] | None = None) -> dict[str, Path]:
        """Write a self-contained copy: COCO JSON and PNG instance masks, plus (with `frame_loader`) the frames in
        the `repsam` layout (backend/data/formats/repsam.py), so `open_dataset(out_dir)` reads the export and a
        fine-tune job can train on it.

        Layout::

            out_dir/annotations.json              COCO (RLE segmentations, XYWH boxes, categories = labels)
            out_dir/masks/<k>.png                 uint16 instance map per image (0 = background, 1..N in
                                                  annotation order; later annotations are drawn over earlier ones)
            out_dir/metadata.json, splits.json    repsam dataset header (with frame_loader)
            out_dir/frames/<k>/rgb.png, depth.png (uint16 mm), instances.png (= masks/<k>.png), semantic.png
                                                  (category ids), meta.json (intrinsics, source frame)

        Args:
            frame_loader: (dataset, frame_index) -> RGBDFrame, e.g. `engine.frame`.
        Returns:
            {"coco": path, "masks": folder, "root": out_dir}.
        """
        final = Path(out_dir)
        with self._lock:
            if not self.annotations:
                raise SessionError(f"session {self.name!r} has no annotations yet: accept a mask before exporting")
            final.parent.mkdir(parents=True, exist_ok=True)
            out = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".{final.name}.", suffix=".tmp"))
            try:
                self._export_into(out, frame_loader)
            except BaseException:
                shutil.rmtree(out, ignore_errors=True)  # a refused export leaves nothing half-written
                raise
            if final.exists():  # the previous export is replaced whole
                old = final.with_name(f".{final.name}.old-{os.getpid()}")
                os.replace(final, old)
                os.replace(out, final)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(out, final)
            return {"coco": final / "annotations.json", "masks": final / "masks", "root": final}

    def _export_into(self, out: Path, frame_loader: Callable[[str, int], Any] | None) -> None:
        """The body of `export`, writing into `out` (a fresh temp folder); called with the lock held."""
        imgs = self.images()
        cat_id = {c: i + 1 for i, c in enumerate(self.categories)}
        stems = {(ds, idx): f"{k:06d}" for k, (ds, idx, _, _) in enumerate(imgs)}
        files: dict[tuple[str, int], str] = {}
        first_k = None
        for ds, idx, fid, (h, w) in imgs:
            stem = stems[(ds, idx)]
            inst = np.zeros((h, w), np.uint16)
            sem = np.zeros((h, w), np.uint16)
            for n, a in enumerate(self.for_frame(ds, idx), start=1):
                inst[a.mask] = n
                sem[a.mask] = cat_id[a.label]
            write_png(out / "masks" / f"{stem}.png", inst)
            if frame_loader is None:
                continue
            fr = frame_loader(ds, idx)
            if fr.rgb.shape[:2] != (h, w):
                raise SessionError(f"frame {idx} of {ds} is now {fr.rgb.shape[1]}x{fr.rgb.shape[0]} but its "
                                   f"masks are {w}x{h}: the dataset changed since annotating")
            fdir = out / "frames" / stem
            write_png(fdir / "rgb.png", fr.rgb, rgb=True)
            write_png(fdir / "depth.png", np.round(np.clip(fr.depth, 0, 65.535) * 1000).astype(np.uint16))
            write_png(fdir / "instances.png", inst)
            write_png(fdir / "semantic.png", sem)
            write_json(fdir / "meta.json", {"intrinsics": fr.intrinsics.to_dict(), "source_dataset": ds,
                                            "source_index": int(idx), "source_frame_id": fid})
            files[(ds, idx)] = f"frames/{stem}/rgb.png"
            first_k = first_k or fr.intrinsics.to_dict()
        coco = self.coco(file_names=files or None)
        for im in coco["images"]:
            im["mask_file"] = f"masks/{stems[(im['dataset'], im['frame_index'])]}.png"
        write_json(out / "annotations.json", coco)
        if frame_loader is not None:
            ids = [stems[(ds, idx)] for ds, idx, _, _ in imgs]
            n_val = len(ids) // 10 if len(ids) >= 5 else 0
            train, val = (ids[: len(ids) - n_val], ids[len(ids) - n_val:]) if n_val else (ids, ids)
            write_json(out / "splits.json", {"train": train, "val": val, "test": []})
            h, w = imgs[0][3]
            write_json(out / "metadata.json", {
                "format": "repsam", "format_version": 1, "generator": "repsam-studio-session",
                "generator_version": SESSION_VERSION, "domain": f"session:{self.name}", "seed": 0,
                "n_frames": len(ids), "width": int(w), "height": int(h), "intrinsics": first_k,
                "classes": {str(v): k for k, v in cat_id.items()},
                "params": {"session": self.name, "val_overlaps_train": not n_val}})

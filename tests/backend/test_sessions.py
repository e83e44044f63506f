"""Annotation sessions: autosave, load, COCO export (checked with pycocotools) and the repsam export layout."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO

from backend.api import open_dataset
from backend.data.synthetic import generate
from backend.sessions import AnnotationSession, SessionError, decode_rle, encode_rle, list_sessions


def _mask(h, w, x0, y0, x1, y1):
    m = np.zeros((h, w), bool)
    m[y0:y1, x0:x1] = True
    return m


def test_rle_round_trip():
    m = _mask(30, 40, 3, 5, 17, 22)
    m[0, 39] = True
    rle = encode_rle(m)
    assert isinstance(rle["counts"], str) and rle["size"] == [30, 40]
    assert np.array_equal(decode_rle(json.loads(json.dumps(rle))), m)


def test_autosave_and_load(tmp_path):
    s = AnnotationSession(tmp_path, "bench-1")
    a = s.add(_mask(20, 30, 2, 2, 10, 8), dataset="demo/bin", frame_index=3, frame_id="000003", label="box",
              model="sam-tiny", score=0.9, iou=0.8, prompt={"points": [[5, 5]], "labels": [1], "box": None})
    s.add(_mask(20, 30, 12, 4, 20, 15), dataset="demo/bin", frame_index=4, frame_id="000004", label="can")
    assert (tmp_path / "bench-1" / "session.json").is_file()
    assert (tmp_path / "bench-1" / "masks" / f"{a.id}.png").is_file()
    assert list_sessions(tmp_path) == ["bench-1"]
    back = AnnotationSession.load(tmp_path, "bench-1")
    assert [x.label for x in back.annotations] == ["box", "can"]
    assert np.array_equal(back.annotations[0].mask, s.annotations[0].mask)
    assert back.annotations[0].prompt["points"] == [[5, 5]] and back.annotations[0].iou == 0.8
    assert back.categories == ["box", "can"]
    back.remove(a.id)
    assert not (tmp_path / "bench-1" / "masks" / f"{a.id}.png").exists()
    assert [x.label for x in AnnotationSession.load(tmp_path, "bench-1").annotations] == ["can"]
    # no temp files left behind by the atomic writes
    assert not [p for p in (tmp_path / "bench-1").rglob(".tmp-*")]


def test_user_errors_say_what_to_do(tmp_path):
    with pytest.raises(SessionError, match="letters, digits"):
        AnnotationSession(tmp_path, "../escape")
    s = AnnotationSession(tmp_path, "ok")
    with pytest.raises(SessionError, match="empty"):
        s.add(np.zeros((4, 4), bool), dataset="d", frame_index=0, label="x")
    with pytest.raises(SessionError, match="class label"):
        s.add(_mask(4, 4, 0, 0, 2, 2), dataset="d", frame_index=0, label="  ")
    with pytest.raises(SessionError, match="no annotations"):
        s.export(tmp_path / "out")
    with pytest.raises(SessionError, match="no session"):
        AnnotationSession.load(tmp_path, "missing")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "session.json").write_text("{not json")
    with pytest.raises(SessionError, match="not a readable session"):
        AnnotationSession.load(tmp_path, "bad")


def test_export_is_valid_coco_and_a_readable_dataset(tmp_path):
    data = generate("transparent", 2, tmp_path / "data" / "transparent", seed=0, width=64, height=48)
    ds = open_dataset(data)
    s = AnnotationSession(tmp_path / "ann", "s1")
    masks = []
    for i in range(2):
        fr = ds[i]
        ids = [k for k in np.unique(fr.instances) if k > 0]
        m = fr.instances == ids[0]
        masks.append(m)
        s.add(m, dataset="transparent", frame_index=i, frame_id=fr.meta["frame_id"], label="glass" if i else "cup")
    s.add(_mask(48, 64, 1, 1, 9, 9), dataset="transparent", frame_index=0, label="cup")
    paths = s.export(tmp_path / "export", frame_loader=lambda d, i: ds[i])

    coco = COCO(str(paths["coco"]))
    assert len(coco.getImgIds()) == 2 and len(coco.getAnnIds()) == 3
    assert sorted(c["name"] for c in coco.loadCats(coco.getCatIds())) == ["cup", "glass"]
    for ann in coco.loadAnns(coco.getAnnIds()):
        m = coco.annToMask(ann).astype(bool)
        assert m.sum() == ann["area"]
        assert ann["bbox"] == list(mask_utils.toBbox(ann["segmentation"]))
    first = coco.loadAnns(coco.getAnnIds(imgIds=[1]))[0]
    assert np.array_equal(coco.annToMask(first).astype(bool), masks[0])

    back = open_dataset(paths["root"])  # the export is a repsam dataset a fine-tune can train on
    assert back.fmt == "repsam" and len(back) == 2
    f0 = back[0]
    assert np.array_equal(f0.rgb, ds[0].rgb)
    assert np.allclose(f0.depth, ds[0].depth, atol=1e-3)
    assert set(np.unique(f0.instances)) == {0, 1, 2}
    assert np.array_equal(f0.instances == 1, masks[0] & ~_mask(48, 64, 1, 1, 9, 9))
    assert len(open_dataset(paths["root"], split="train")) == 2

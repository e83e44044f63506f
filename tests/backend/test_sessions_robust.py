"""A damaged session.json is a SessionError, never a raw Python error or a 9 GiB allocation; an annotation id
never names a file outside the session; a refused export leaves nothing (issue 35, item 9)."""

from __future__ import annotations

import json
import types

import numpy as np
import pytest

from backend.sessions import AnnotationSession, SessionError


def _session(tmp_path):
    s = AnnotationSession(tmp_path, "s")
    m = np.zeros((20, 30), bool)
    m[2:10, 3:12] = True
    s.add(m, dataset="d", frame_index=0, frame_id="000000", label="box")
    return s


def _rewrite(tmp_path, change):
    f = tmp_path / "s" / "session.json"
    d = json.loads(f.read_text())
    f.write_bytes(change(d) if callable(change) else change)


@pytest.mark.parametrize("change", [
    b"\xff\xfe not utf-8", b"[1, 2]", b"{",
    lambda d: json.dumps({**d, "annotations": ["x"]}).encode(),
    lambda d: json.dumps({**d, "todo": "abc"}).encode(),
    lambda d: json.dumps({**d, "created": "soon"}).encode(),
    lambda d: json.dumps({**d, "annotations": [{**d["annotations"][0], "rle": {"size": [-5, 30], "counts": "0"}}]}).encode(),
    lambda d: json.dumps({**d, "annotations": [{**d["annotations"][0], "rle": {"size": [100000, 100000],
                                                                                "counts": "0"}}]}).encode(),
    lambda d: json.dumps({**d, "annotations": [{**d["annotations"][0], "frame_index": "x"}]}).encode(),
    lambda d: json.dumps({**d, "annotations": [{**d["annotations"][0], "frame_index": 1e400}]}).encode(),
])
def test_a_damaged_session_file_is_a_session_error(tmp_path, change):
    _session(tmp_path)
    _rewrite(tmp_path, change)
    with pytest.raises(SessionError):
        AnnotationSession.load(tmp_path, "s")


def test_an_annotation_id_never_opens_a_file_outside_the_session(tmp_path):
    _session(tmp_path)
    (tmp_path / "outside.png").write_bytes(b"\x89PNG not read")
    ann = lambda d: {k: v for k, v in d["annotations"][0].items() if k != "rle"}  # noqa: E731
    _rewrite(tmp_path, lambda d: json.dumps({**d, "annotations": [{**ann(d), "id": "../../../../outside"}]}).encode())
    opened = []
    import builtins

    real_open = builtins.open
    with pytest.MonkeyPatch.context() as mp:  # record (not replace) every file the load opens
        mp.setattr(builtins, "open", lambda f, *a, **k: opened.append(str(f)) or real_open(f, *a, **k))
        with pytest.raises(SessionError, match="id"):
            AnnotationSession.load(tmp_path, "s")
    assert not any("outside" in f for f in opened)


def test_a_refused_export_leaves_nothing_and_a_good_one_replaces_the_old_whole(tmp_path):
    s = _session(tmp_path)
    frame = lambda w, h: types.SimpleNamespace(rgb=np.zeros((h, w, 3), np.uint8))  # noqa: E731
    out = tmp_path / "export"
    with pytest.raises(SessionError, match="dataset changed"):
        s.export(out, frame_loader=lambda ds, i: frame(31, 20))  # mask 30x20, frame 31x20
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == ["s"]
    s.export(out)
    assert sorted(p.name for p in out.iterdir()) == ["annotations.json", "masks"]
    with pytest.raises(SessionError):
        s.export(out, frame_loader=lambda ds, i: frame(31, 20))
    assert sorted(p.name for p in out.iterdir()) == ["annotations.json", "masks"]  # the old export untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["export", "s"]

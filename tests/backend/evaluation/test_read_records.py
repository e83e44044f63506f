"""instances.jsonl: parsed once per version of the file, bad lines skipped and reported, a torn tail repaired
before the next append (issue 35, item 6)."""

from __future__ import annotations

import json
import math

import pytest

from backend.evaluation.records import _parsed, append_records, done_frames, read_records, scan_records


def rec(model="a", frame=0, inst=1, iou=0.5, **kw):
    return {"dataset": "d", "frame_index": frame, "frame_id": str(frame), "instance_id": inst, "model": model,
            "prompt": "point", "iou": iou, "bf1": 0.5, **kw}


def test_records_are_cached_per_file_version_and_returned_fresh(tmp_path):
    path = tmp_path / "instances.jsonl"
    assert read_records(path) == []
    append_records(path, [rec("a")])
    _parsed.cache_clear()
    first = read_records(path)
    first[0]["iou"] = -1.0  # a caller changing its copy does not change the next read
    assert read_records(path) == [rec("a")] and _parsed.cache_info().hits == 1


def test_a_torn_tail_is_cut_before_the_next_append_so_no_record_fuses_with_it(tmp_path):
    path = tmp_path / "instances.jsonl"
    append_records(path, [rec("a", inst=1)])
    with path.open("a") as f:
        f.write(json.dumps(rec("a", inst=2))[:25])  # the run was killed mid-line
    assert [r["instance_id"] for r in read_records(path)] == [1]
    append_records(path, [rec("b", inst=3), rec("c", inst=4)])  # the resumed run goes on
    assert [(r["model"], r["instance_id"]) for r in read_records(path)] == [("a", 1), ("b", 3), ("c", 4)]
    assert scan_records(path).skipped == () and path.read_bytes().endswith(b"\n")


@pytest.mark.parametrize("line, why", [
    (b"[1, 2]", "list"), (b'{"foo": 1}', "model"), (b"\xff\xfe{}", "UTF-8"), (b"not json", "JSON"),
    (json.dumps(rec(iou=math.nan)).encode(), "iou"), (json.dumps(rec(iou=7.0)).encode(), "iou"),
    (json.dumps(rec(iou="0.5")).encode(), "iou"),
])
def test_bad_lines_are_skipped_and_reported_never_raised(tmp_path, line, why):
    path = tmp_path / "instances.jsonl"
    path.write_bytes(json.dumps(rec("a")).encode() + b"\n" + line + b"\n" + json.dumps(rec("b")).encode() + b"\n")
    scan = scan_records(path)
    assert [r["model"] for r in scan.records] == ["a", "b"]
    assert len(scan.skipped) == 1 and scan.skipped[0][0] == 2 and why in scan.skipped[0][1]


def test_nan_is_never_written(tmp_path):
    path = tmp_path / "instances.jsonl"
    with pytest.raises(ValueError):
        append_records(path, [rec(iou=math.nan)])
    assert not path.exists() or path.read_bytes() == b""


def test_a_batch_cut_short_is_not_done_and_its_redo_counts_once(tmp_path):
    path = tmp_path / "instances.jsonl"
    batch = [rec("a", inst=i, batch=3) for i in (1, 2, 3)]
    append_records(path, batch[:2])  # the crash cut the frame's batch short
    assert done_frames(read_records(path)) == set()
    append_records(path, batch)  # redone whole
    assert done_frames(read_records(path)) == {(0, "a")} and len(read_records(path)) == 3

"""instances.jsonl is parsed once per version of the file, and every read sees what was appended since."""

from __future__ import annotations

import json

from backend.evaluation.records import _parsed, read_records


def test_records_are_cached_per_file_version_and_returned_fresh(tmp_path):
    path = tmp_path / "instances.jsonl"
    assert read_records(path) == []
    path.write_text(json.dumps({"model": "a", "iou": 0.5}) + "\n" + '{"model": "b", "io')  # a torn last line
    _parsed.cache_clear()
    first = read_records(path)
    assert first == [{"model": "a", "iou": 0.5}]
    first[0]["iou"] = -1.0  # a caller changing its copy does not change the next read
    assert read_records(path) == [{"model": "a", "iou": 0.5}] and _parsed.cache_info().hits == 1
    with path.open("a") as f:
        f.write('u": 0.1}\n' + json.dumps({"model": "c", "iou": 0.9}) + "\n")  # the run goes on
    assert [r["model"] for r in read_records(path)] == ["a", "b", "c"]

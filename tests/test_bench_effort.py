"""bench/bench_effort.py's report: rows compare only objects every model finished, the paired tests are Wilcoxon
over objects with Holm across the family, and Holm's adjustment is the textbook step-down."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import wilcoxon

from bench.bench_effort import MODELS, holm_adjust, report


def test_holm_adjust_is_step_down_and_monotone():
    assert holm_adjust([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert holm_adjust([0.5, 0.9]) == pytest.approx([1.0, 1.0])


def test_report_pairs_objects_and_adjusts_the_family(tmp_path):
    rng = np.random.default_rng(0)
    recs = []
    for i in range(12):
        for m in MODELS:
            k = int(rng.integers(1, 21)) if m == "zero-shot" else int(rng.integers(1, 8))
            ious = [0.5] * (k - 1) + [0.95] * (21 - k)
            recs.append({"dataset": "tabletop", "frame_index": i // 3, "frame_id": str(i // 3), "instance_id": i,
                         "model": m, "prompt": "clicks", "ious": ious[:20], "iou": ious[19], "bf1": 0.5,
                         "material": "opaque"})  # a click record's iou / bf1 are its final mask's
    recs.append({**recs[0], "instance_id": 99})  # only zero-shot saw it: left out of every row
    (tmp_path / "tabletop").mkdir()
    (tmp_path / "tabletop" / "instances.jsonl").write_text("\n".join(json.dumps(r) for r in recs) + "\n")
    res = report(("tabletop",), out=tmp_path)
    dom = res["domains"]["tabletop"]
    assert dom["objects"] == 12 and dom["overall"]["zero-shot"]["n"] == 12
    tests = [t for t in res["tests"] if t["threshold"] == 0.90]
    assert len(tests) == len(MODELS) - 1
    zs = {r["instance_id"]: r["ious"].index(0.95) + 1 for r in recs if r["model"] == "zero-shot" and r["instance_id"] < 99}
    lora = {r["instance_id"]: r["ious"].index(0.95) + 1 for r in recs if r["model"] == "lora"}
    d = np.array([zs[i] - lora[i] for i in range(12)], float)
    t = next(t for t in tests if t["model"] == "lora")
    assert t["saved"] == pytest.approx(d.mean()) and t["p"] == pytest.approx(wilcoxon(d).pvalue)
    assert [x["p_holm"] for x in tests] == pytest.approx(holm_adjust([x["p"] for x in tests]))
    assert res["complete"] == {"tabletop": False}  # the number of test frames is unknown: not complete
    assert report(("tabletop",), out=tmp_path, totals={"tabletop": 4})["complete"] == {"tabletop": True}
    assert report(("tabletop",), out=tmp_path, totals={"tabletop": 5})["complete"] == {"tabletop": False}

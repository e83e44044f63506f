"""docs/results.md's Failure signals section and README's sentence come from the bench's summary JSON (file reading
only), and say whether the combination ships."""

from __future__ import annotations

import json

import numpy as np

from backend.evaluation.signal_validation import validate
from tests.fixtures.scripts import load_script


def _summary(tmp_path, informative: str):
    rng = np.random.default_rng(0)
    rows = []
    for d in ("tabletop", "transparent", "clutter"):
        for y in rng.uniform(0, 1, 40):
            r = {"domain": d, "model": "zero-shot", "iou": float(y), "predicted_iou": float(y + rng.normal(0, 0.5)),
                 "stability": float(rng.uniform()), "jitter": float(rng.uniform()),
                 "depth_boundary": float(rng.uniform()), "depth_spread": None, "disagreement": None}
            r[informative] = float(y) if informative == "predicted_iou" else float(y + rng.normal(0, 0.05))
            rows.append(r)
    res = {"command": "python -m bench.bench_signals", "base_identity": "sam-tiny@sha256:00000000000000aa",
           "machine": {"cpus": 2, "load_avg": [3.0, 2.0, 1.0]}, "cpu": "AMD EPYC", "models": {"zero-shot": "sam-tiny"},
           "study_domains": ["tabletop", "transparent"], "demo_domains": ["clutter"], "demo_seed": 37,
           "prompt": "farthest interior point (click 1)", "n_boot": 20,
           "counts": {d: {"rows": 40, "objects": 40, "frames": 5} for d in ("tabletop", "transparent", "clutter")},
           **validate(rows, n_boot=20)}
    path = tmp_path / "summary.json"
    path.write_text(json.dumps(res))
    return path


def test_section_tables_every_signal_and_says_the_combination_ships(tmp_path):
    mod = load_script("signal_tables")
    path = _summary(tmp_path, "jitter")
    text = "\n".join(mod.section(lambda ids: [f"weights {sorted(ids)}"], path))
    assert text.startswith("## Failure signals") and "weights ['sam-tiny@sha256:00000000000000aa']" in text
    for label in ("SAM's predicted IoU", "prompt jitter", "combination (leave-one-domain-out)"):
        assert text.count(f"| {label} |") == 3, label
    assert "beats SAM's predicted IoU alone on 3 of 3 domains" in text and "ships as the Failures tab" in text
    assert "| tabletop | 40 | depth MAD (lower = right) | - |" in text  # no depth at all: not available
    assert "ships as" in "\n".join(mod.headline(path))


def test_section_says_so_when_the_combination_does_not_ship(tmp_path):
    mod = load_script("signal_tables")
    text = "\n".join(mod.section(lambda ids: [], _summary(tmp_path, "predicted_iou")))
    assert "does NOT ship" in text
    assert mod.headline(tmp_path / "missing.json") == []
    assert "No failure-signal validation yet" in "\n".join(mod.section(lambda ids: [], tmp_path / "missing.json"))

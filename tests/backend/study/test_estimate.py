"""`--dry-run`: every cell of a suite with its device time, from a measured cell (real steps + evaluation)."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from backend.data.imageio import write_json
from backend.study.estimate import estimate_suite, format_estimate, measure_cell
from backend.study.suite import SUITES, base_identity

MEASURED = {"device": "cpu", "setup_s": 2.0, "step_s": 1.5, "measured_batch": 1, "eval_s_per_frame": 0.5,
            "steps_timed": 3, "frames_timed": 2, "cell": "repsam / toy / seed 42"}


def test_every_cell_is_charged_from_the_measurement(tmp_path):
    suite = replace(SUITES["smoke"], seeds=(42, 123), batch_images=4)
    write_json(tmp_path / "cells" / "lora__toy__s42.json",
               {"variant": "lora", "domain": "toy", "seed": 42, "base": base_identity(suite)})
    est = estimate_suite(suite, out=tmp_path, workers=2, measure=MEASURED)
    cells = {(c["variant"], c["seed"]): c for c in est["cells"]}
    assert len(cells) == 8 and est["totals"]["to_run"] == 7 and cells[("lora", 42)]["done"]
    # setup + steps x s/step x (batch 4 / measured 1) + eval frames x s/frame
    assert cells[("repsam", 123)]["seconds"] == pytest.approx(2.0 + 2 * 1.5 * 4 + 2 * 0.5)
    assert cells[("zero-shot", 42)]["seconds"] == pytest.approx(2.0 + 2 * 0.5) and cells[("zero-shot", 42)]["steps"] == 0
    todo = sum(c["seconds"] for c in est["cells"] if not c["done"])
    assert est["totals"]["device_hours"] == pytest.approx(todo / 3600, abs=1e-3)
    assert est["totals"]["wall_hours"] == pytest.approx(todo / 3600 / 2, abs=1e-3)
    text = format_estimate(est)
    assert "8 cells (7 to run)" in text and "| repsam | toy | 2 | 2 | 2 | 15 | 2 |" in text
    from backend.machine import cpu_name

    assert est["machine"]["cpu"] == cpu_name() and cpu_name() in text  # which CPU the seconds were measured on
    json.dumps(est, allow_nan=False)


def test_a_real_cell_is_measured():
    suite = replace(SUITES["smoke"], batch_images=2)
    m = measure_cell(suite, data_root=None, device="cpu", threads=1, steps=2, eval_frames=1)
    assert m["device"] == "cpu" and m["measured_batch"] == 1 and m["steps_timed"] == 2 and m["frames_timed"] == 1
    assert m["step_s"] > 0 and m["eval_s_per_frame"] > 0 and m["cell"] == "repsam / toy / seed 42"


def test_the_lr_stage_is_charged_too(tmp_path):
    suite = replace(SUITES["smoke"], batch_images=4, lr_grid=(1e-4, 1e-3), lr_val_frames=2)
    write_json(tmp_path / "lr" / "lora__toy__lr0.0001.json", {"base": base_identity(suite), "val_point_miou": 0.5})
    write_json(tmp_path / "lr" / "lora__toy__lr0.001.json", {"base": "other-weights", "val_point_miou": 0.5})
    est = estimate_suite(suite, out=tmp_path, workers=2, measure=MEASURED)
    trials = {(t["method"], t["lr"]): t for t in est["lr_trials"]}
    assert set(trials) == {("lora", 1e-4), ("lora", 1e-3), ("repsam", 1e-4), ("repsam", 1e-3)}
    assert trials[("lora", 1e-4)]["done"] and not trials[("lora", 1e-3)]["done"]  # other weights: to run again
    assert trials[("repsam", 1e-3)]["seconds"] == pytest.approx(2.0 + 2 * 1.5 * 4 + 2 * 0.5)
    t = est["totals"]
    assert (t["lr_trials"], t["lr_trials_to_run"]) == (4, 3) and t["lr_hours"] == pytest.approx(3 * 15 / 3600, abs=1e-3)
    cells = sum(c["seconds"] for c in est["cells"] if not c["done"])
    assert t["device_hours"] == pytest.approx((cells + 3 * 15) / 3600, abs=1e-3)
    assert "lr stage: 4 trials on the validation split (3 to run)" in format_estimate(est)

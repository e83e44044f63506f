"""Evaluation: deterministic prompts, per-instance averaging, per-dataset and overall means, latency."""

from __future__ import annotations

import numpy as np
import pytest

from backend.training.data import toy_frames
from backend.training.evaluator import evaluate
from backend.training.run import load_run


@pytest.fixture(scope="module")
def model(depth_run):
    return load_run(depth_run.run_dir)


def test_scores_per_instance_and_dataset(model):
    frames = toy_frames("test", 3)
    res = evaluate(model, frames, name="toy")
    d = res.datasets["toy"]
    assert d["n_frames"] == 3 and d["n_instances"] == sum(len(f.instance_ids) for f in frames)
    assert len(d["per_instance"]["point_iou"]) == d["n_instances"]
    assert d["point"]["miou"] == pytest.approx(np.mean(d["per_instance"]["point_iou"]), abs=1e-4)
    for p in ("point", "box"):
        assert all(0 <= d[p][m] <= 1 for m in ("miou", "bf1_2px", "bf1_diag"))
    assert d["latency_ms"]["frame"] >= d["latency_ms"]["embed"] > 0


def test_deterministic_and_overall_is_mean_over_datasets(model):
    frames = toy_frames("test", 2)
    a = evaluate(model, {"a": frames[:1], "b": frames[1:]})
    again = evaluate(model, {"a": frames[:1], "b": frames[1:]})
    assert a.datasets["a"]["point"] == again.datasets["a"]["point"]
    assert a.score("box", "miou") == pytest.approx((a.datasets["a"]["box"]["miou"] + a.datasets["b"]["box"]["miou"]) / 2)
    by_name = evaluate(model, "toy:2", split="test")
    assert by_name.datasets["toy:2"]["point"] == evaluate(model, frames, name="x").datasets["x"]["point"]


def test_masks_are_scored_as_the_studio_shows_them(model):
    """The model's own mask upscale by default (sam-tiny's guided filter), recorded; None = SAM's bilinear."""
    from backend.models.refine import GuidedRefineConfig

    frames = toy_frames("test", 2)
    assert model.mask_refine == GuidedRefineConfig()  # the run is on sam-tiny
    default = evaluate(model, frames, name="t").datasets["t"]
    plain = evaluate(model, frames, name="t", refine=None).datasets["t"]
    wide = evaluate(model, frames, name="t", refine=GuidedRefineConfig(radius=32, eps=1e-2)).datasets["t"]
    assert default["mask_refine"] == GuidedRefineConfig().to_dict() and plain["mask_refine"] is None
    assert wide["mask_refine"]["radius"] == 32
    ious = [np.array(d["per_instance"]["point_iou"]) for d in (default, plain, wide)]
    assert not np.array_equal(ious[0], ious[1]) and not np.array_equal(ious[0], ious[2])
    with pytest.raises(ValueError, match="GuidedRefineConfig or None"):
        evaluate(model, frames, refine="guided")

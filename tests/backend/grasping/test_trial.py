"""One trial end to end with real pybullet and the real renderer: grasp, empty mask, determinism, step limit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from backend.grasping.segmenters import oracle
from backend.grasping.trial import TrialResult, prepare_scene, prepare_trial, run_trial

from .conftest import box_on_table, top_camera


def _prep(cfg, sensor, **kw):
    scene = box_on_table(**kw)
    return prepare_scene(scene, top_camera(scene, width=cfg.image_width, height=cfg.image_height), sensor, cfg,
                         entropy=[7, 0, 0])


def test_oracle_grasps_and_lifts_a_single_box(fast_cfg, ideal):
    prep = _prep(fast_cfg, ideal)
    assert prep.target == 1
    r = run_trial(prep, oracle, model="oracle")
    assert r.success, r.attempts
    assert r.failure == "" and r.regrasps == 0 and not r.collision
    assert r.iou == pytest.approx(1.0)
    a = r.attempts[0]
    assert a["lifted"] >= fast_cfg.success_height
    assert 0.04 < a["grasp"]["width"] < 0.075  # the box's 5 or 7 cm side, not its 8 cm height
    assert a["max_slip"] < fast_cfg.slip_threshold
    # the mask-sensitive outcomes: the grasp sits on the box's centre and only the box is between the fingers
    assert r.grasp_offset_m < 0.03 and a["grasp_offset_m"] == pytest.approx(r.grasp_offset_m, abs=1e-5)
    assert r.finger_on_target == pytest.approx(1.0) and a["finger_on_target"] == pytest.approx(1.0)


def test_panda_arm_grasps_the_same_box(fast_cfg, ideal):
    cfg = dataclasses.replace(fast_cfg, robot="panda")
    r = run_trial(_prep(cfg, ideal), oracle, model="oracle")
    assert r.success, r.attempts


def test_empty_mask_is_a_recorded_failure_not_a_crash(fast_cfg, ideal):
    prep = _prep(fast_cfg, ideal)
    r = run_trial(prep, lambda frame, point: np.zeros((frame.height, frame.width), bool), model="empty")
    assert not r.success
    assert r.failure == "no_grasp"
    assert r.iou == 0.0
    assert [a["outcome"] for a in r.attempts] == ["no_grasp"] * (fast_cfg.max_regrasps + 1)
    assert r.regrasps == fast_cfg.max_regrasps
    # And it survives a JSON round trip.
    assert TrialResult.from_dict(r.to_dict()).outcome() == r.outcome()


def test_same_seed_same_outcome(fast_cfg):
    a = prepare_trial("standard", 3, 1, fast_cfg)
    b = prepare_trial("standard", 3, 1, fast_cfg)
    assert a.target == b.target and a.target_info == b.target_info
    assert np.array_equal(a.frame.rgb, b.frame.rgb) and np.array_equal(a.frame.depth, b.frame.depth)
    ra, rb = run_trial(a, oracle, model="oracle"), run_trial(b, oracle, model="oracle")
    assert ra.outcome() == rb.outcome()
    assert [x.get("grasp") for x in ra.attempts] == [x.get("grasp") for x in rb.attempts]
    assert ra.steps == rb.steps


def test_a_trial_never_runs_past_its_step_limit(fast_cfg, ideal):
    cfg = dataclasses.replace(fast_cfg, max_steps=150)
    prep = _prep(cfg, ideal)
    r = run_trial(prep, oracle, model="oracle")
    assert not r.success and r.failure == "step_limit"
    settle_steps = int(cfg.settle_s * 3 / cfg.time_step) + 10
    assert r.steps <= settle_steps + cfg.max_steps


def test_box_only_includes_the_neighbour_and_plans_on_it(fast_cfg, ideal):
    """A second box right next to the target: the box-only mask covers part of it, the oracle does not."""
    import trimesh

    extra = [("box", trimesh.creation.box(extents=(0.05, 0.05, 0.06)), (0.0, 0.075))]
    prep = _prep(fast_cfg, ideal, extra=extra, yaw=0.0)
    r_or = run_trial(prep, oracle, model="oracle")
    from backend.grasping.segmenters import box_only

    r_box = run_trial(prep, box_only, model="box-only")
    assert r_or.iou == pytest.approx(1.0)
    assert r_box.iou < r_or.iou
    assert r_or.success, r_or.attempts

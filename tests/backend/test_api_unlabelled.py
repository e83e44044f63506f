"""Ranking an unlabelled recording by the validated label-free signal through the api, and sending it to a session."""

from __future__ import annotations

import numpy as np
import pytest

from backend.api import Engine, EngineConfig
from backend.errors import ConfigError
from backend.evaluation.failure_ranking import default_ranking
from backend.sessions import AnnotationSession
from tests.fixtures.recordings import aligned_recording, render_rig

pytestmark = pytest.mark.slow

GRID = {"points_per_side": 4, "pred_iou_thresh": 0.5, "stability_score_thresh": 0.7}  # 16 prompts: a cheap test


@pytest.fixture(scope="module")
def engine(tmp_path_factory):
    root = tmp_path_factory.mktemp("unlabelled")
    rig = render_rig(2, width=160, height=120)
    aligned_recording(root / "data" / "robot.bag", rig, kind="ros1")
    eng = Engine(EngineConfig(data_root=root / "data", workspace=root / "ws", threads=1))
    yield eng
    eng.close()


def test_an_unlabelled_recording_is_ranked_least_confident_first_and_sent_to_a_session(engine):
    ds = engine.open_dataset("robot.bag")
    assert not any(ds[i].instance_ids.size for i in range(len(ds)))  # no ground truth anywhere
    r = engine.rank_unlabelled("robot.bag", model="sam-tiny", max_frames=1, everything=GRID)
    assert r["ranking"] == default_ranking() == engine.ranking_choices()[0]
    assert r["frames"] == [0] and len(r["rows"]) >= 2
    conf = [row["confidence"] for row in r["rows"]]
    assert conf == sorted(conf)  # probably wrong first
    for row in r["rows"]:
        assert 0.0 <= row["stability"] <= 1.0 and 0.0 <= row["jitter"] <= 1.0
        assert row["depth_spread"] is not None and row["depth_spread"] >= 0.0  # the rig's depth is valid
    assert engine.rankings()[0] == r["name"] and engine.ranking(r["name"])["rows"] == r["rows"]
    # another ranking orders the same masks by that signal, from the saved signals (no model runs)
    by_jitter = engine.rerank(r["name"], "jitter")
    assert [row["confidence"] for row in by_jitter["rows"]] == sorted(row["jitter"] for row in r["rows"])
    assert engine.ranking(r["name"])["ranking"] == "jitter"
    r = engine.rerank(r["name"], r["ranking"] if r["ranking"] != "jitter" else "predicted_iou")
    s = engine.ranking_to_session(r["name"], n=5)
    assert [t["frame_id"] for t in s.todo] == list(dict.fromkeys(row["frame_id"] for row in r["rows"]))[:5]
    assert all(t["dataset"] == "robot.bag" and "probably wrong" in t["note"] for t in s.todo)
    reloaded = AnnotationSession.load(engine.config.workspace / "annotations", s.name)
    assert reloaded.todo == s.todo


def test_a_sessions_prompts_are_ranked_and_bad_requests_are_refused(engine):
    ds = engine.open_dataset("robot.bag")
    f = ds[0]
    s = AnnotationSession.open_or_create(engine.config.workspace / "annotations", "mine")
    h, w = f.depth.shape
    for x, y in ((w // 2, h // 2), (w // 4, h // 4)):
        m = np.zeros((h, w), bool)
        m[y - 3:y + 3, x - 3:x + 3] = True
        s.add(m, dataset="robot.bag", frame_index=0, frame_id=str(ds.ids[0]), label="thing",
              prompt={"points": [[x, y]], "labels": [1], "box": None})
    r = engine.rank_unlabelled("robot.bag", model="sam-tiny", source="session", session="mine")
    assert sorted(row["annotation"] for row in r["rows"]) == [1, 2]
    with pytest.raises(ConfigError, match="unknown model"):
        engine.rank_unlabelled("robot.bag", model="nope")
    with pytest.raises(ConfigError, match="source"):
        engine.rank_unlabelled("robot.bag", model="sam-tiny", source="magic")
    with pytest.raises(ConfigError, match="unknown ranking"):
        engine.rank_unlabelled("robot.bag", model="sam-tiny", ranking="vibes")
    with pytest.raises(ConfigError, match="no readable ranking"):
        engine.ranking("missing")

"""End-to-end in real headless Chromium: "Segment everything" from the Compare tab, one instance accepted into the
session with its button, and a click evaluation's object replayed click by click from the Failures tab."""

from __future__ import annotations

import pytest

from backend.evaluation.runner import EvaluationConfig, evaluate_dataset

pytestmark = pytest.mark.browser


def test_segment_everything_accept_one_and_replay_clicks(open_tab, studio, engine, e2e_root):
    tab = open_tab()
    tab.wait_mounted()
    tab.open_tab("Compare")
    after = studio.events.last_seq
    tab.click_button("Segment everything")
    ev = studio.events.wait("everything", client_id=tab.cid, after=after, timeout=240)
    assert ev.data["masks"] == len(tab.ui.state.everything) > 0
    tab.click_button("Accept instance")
    acc = studio.events.wait("accepted", client_id=tab.cid, after=ev.seq, timeout=60)
    ann = tab.ui.session.session.annotations[-1]
    assert acc.data["id"] == ann.id and ann.area == tab.ui.state.everything[0]["area"]
    tab.shot("e2e_everything")
    # a click evaluation of one frame; the Failures tab lists it and replays its costliest object's clicks
    cfg = EvaluationConfig(models=("sam-tiny",), dataset=str(e2e_root / "data" / "transparent"), split=None,
                           prompt="clicks", max_clicks=3, max_frames=1, out=str(engine.evaluations_dir / "clicks"),
                           min_area_px=16)
    evaluate_dataset(cfg)
    tab.open_tab("Failures")
    after = studio.events.last_seq
    tab.click_button("Refresh evaluations")
    studio.events.wait("failures_drawn", client_id=tab.cid, after=after, timeout=60,
                       where=lambda e: e.data["evaluation"] == "clicks")
    rec = tab.ui.failures.effort._rows[0]
    after = studio.events.last_seq
    tab.click_button("Replay clicks")
    last = studio.events.wait("replay_click", client_id=tab.cid, after=after, timeout=180,
                              where=lambda e: e.data["k"] == len(rec["clicks"]))
    assert [last.data["x"], last.data["y"], int(last.data["positive"])] == rec["clicks"][-1]
    tab.shot("e2e_replay")

"""End-to-end: in real headless Chromium, the Failures tab ranks an UNLABELLED recording by the validated label-free
signal ("probably wrong, annotate first") and sends its least confident frame to an annotation session."""

from __future__ import annotations

import pytest

from backend.api import Engine, EngineConfig
from backend.sessions import AnnotationSession
from repsam_ui.server import Studio, StudioConfig
from tests.e2e.conftest import Tab
from tests.fixtures.recordings import aligned_recording, render_rig

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture(scope="module")
def unlabelled_studio(tmp_path_factory):
    root = tmp_path_factory.mktemp("e2e_unlabelled")
    aligned_recording(root / "data" / "robot.bag", render_rig(2, width=160, height=120), kind="ros1")
    eng = Engine(EngineConfig(data_root=root / "data", workspace=root / "ws", threads=1))
    s = Studio(eng, port=0, config=StudioConfig(job_poll_s=0.3))
    yield s
    s.stop()
    eng.close()


def test_rank_an_unlabelled_recording_and_send_one_frame_to_a_session(unlabelled_studio, browser):
    studio = unlabelled_studio
    tab = Tab(studio, browser)
    try:
        tab.wait_mounted()
        ui = tab.ui
        assert ui.state.dataset == "robot.bag"
        view = ui.failures.unlabelled
        tab.open_tab("Failures")
        tab.page.get_by_text("Without labels: probably wrong, annotate first").first.click()
        view.frames.value = 1
        after = studio.events.last_seq
        tab.click_button("Rank unlabelled frames")
        ev = studio.events.wait("unlabelled_ranked", client_id=tab.cid, after=after, timeout=400)
        ranked = studio.engine.ranking(ev.data["name"])
        assert ev.data["rows"] == len(ranked["rows"]) > 0 and ev.data["ranking"] == ranked["ranking"]
        conf = [r["confidence"] for r in ranked["rows"]]
        assert conf == sorted(conf)
        tab.page.wait_for_function("() => document.body.innerText.includes('least confident by')")
        view.n.value = 1
        after = studio.events.last_seq
        tab.click_button("Send least confident frames to a session")
        sent = studio.events.wait("unlabelled_sent", client_id=tab.cid, after=after, timeout=60)
        s = AnnotationSession.load(studio.engine.config.workspace / "annotations", sent.data["session"])
        assert [t["frame_id"] for t in s.todo] == [ranked["rows"][0]["frame_id"]]
        tab.page.wait_for_function(f"() => document.body.innerText.includes('{sent.data['session']}')")
        tab.shot("e2e_unlabelled")
    finally:
        tab.close()

"""End-to-end in real headless Chromium: on a `sequence` scene, click an object, Propagate, the timeline flags a
frame, Next flagged opens it, a click corrects it, Accept frame promotes it and Propagate resumes from there;
the session holds the propagated masks marked as such."""

from __future__ import annotations

import pytest

from backend.data.synthetic import generate
from backend.data.synthetic.domains import domain_config
from tests.e2e.test_studio_browser import _click_object

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture(scope="module")
def e2e_root(tmp_path_factory):  # overrides conftest's: only a sequence dataset (seed 0 flags a frame)
    root = tmp_path_factory.mktemp("e2e-seq")
    generate("sequence", 6, root / "data" / "sequence", seed=0, width=160, height=120,
             config=domain_config("sequence", frames_per_scene=6))
    return root


def test_propagate_stop_at_a_flagged_frame_correct_and_resume(open_tab):
    tab = open_tab()
    tab.wait_mounted()
    ui, ev = tab.ui, tab.studio.events
    ev_click, obj, after = _click_object(tab)
    ev.wait("masks", client_id=tab.cid, after=after, timeout=120)
    tab.open_tab("Sequence")
    after = ev.last_seq
    tab.click_button("Propagate")
    done = ev.wait("propagated", client_id=tab.cid, after=after, timeout=240)
    assert done.data["start"] == 0 and done.data["flagged"], done.data
    flagged = done.data["flagged"][0]
    tab.page.wait_for_function("() => document.body.innerText.includes('flagged frames: ')")
    assert "F" in ui.sequence.timeline.content
    after = ev.last_seq
    tab.click_button("Next flagged")
    assert ev.wait("flagged_opened", client_id=tab.cid, after=after, timeout=60).data["index"] == flagged
    ev.wait("cloud_sent", client_id=tab.cid, after=after, timeout=60)
    assert ui.state.frame_index == flagged
    ev_click, obj2, after = _click_object(tab)  # the correction: a click on the object at the flagged frame
    ev.wait("masks", client_id=tab.cid, after=after, timeout=120)
    after = ev.last_seq
    tab.click_button("Accept frame")
    acc = ev.wait("frame_accepted", client_id=tab.cid, after=after, timeout=60)
    assert acc.data["index"] == flagged and acc.data["objects"]
    session = ui.state.session
    mine = [a for a in session.for_frame(ui.state.dataset, flagged) if a.obj is not None]
    assert mine and all(a.status == "accepted" for a in mine)
    after = ev.last_seq
    tab.click_button("Propagate")
    again = ev.wait("propagated", client_id=tab.cid, after=after, timeout=240)
    assert again.data["start"] == flagged
    tl = tab.studio.engine.timeline(ui.state.dataset, flagged, model=ui.state.selected_models[0])
    k = acc.data["objects"][0]
    assert tl["objects"][k][tl["indices"].index(flagged)] == "accepted"
    assert any(s in ("propagated", "flagged") for s in tl["objects"][k][tl["indices"].index(flagged) + 1:]) or \
        flagged == tl["indices"][-1]
    assert any(a.status == "propagated" for a in session.annotations)
    tab.shot("e2e_sequence")

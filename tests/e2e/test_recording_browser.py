"""End-to-end: a ROS 1 bag in the data root opens in the studio (no conversion step) as a point cloud in real
headless Chromium; the frame slider steps through it with timestamps; a click on an object segments it."""

from __future__ import annotations

import numpy as np
import pytest

from backend.api import Engine, EngineConfig
from backend.data.recording.writer import write_recording
from repsam_ui.server import Studio, StudioConfig
from tests.e2e.conftest import Tab
from tests.fixtures.recordings import T_COLOUR_DEPTH, render_rig, stamps

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def rig():
    return render_rig(2, width=160, height=120, depth_size=(128, 96))


@pytest.fixture(scope="module")
def rec_studio(tmp_path_factory, rig):
    root = tmp_path_factory.mktemp("e2e_rec")
    t = stamps(2, period_ns=100_000_000)
    write_recording(root / "data" / "robot.bag", [(ti, f.rgb) for ti, f in zip(t, rig.colour)],
                    [(ti + 3_000_000, f.depth) for ti, f in zip(t, rig.depth)], colour_k=rig.colour_k,
                    depth_k=rig.depth_k, kind="ros1", T_colour_depth=T_COLOUR_DEPTH)
    eng = Engine(EngineConfig(data_root=root / "data", workspace=root / "ws"))
    s = Studio(eng, port=0, config=StudioConfig(job_poll_s=0.3))
    yield s
    s.stop()
    eng.close()


def test_a_bag_opens_as_a_point_cloud_and_a_click_segments_an_object(rec_studio, browser, rig):
    tab = Tab(rec_studio, browser)
    try:
        tab.wait_mounted("/rgbd_cam/points")
        ui = tab.ui
        assert ui.state.dataset == "robot.bag" and ui.state.n_frames == 2
        body = tab.page.inner_text("body")
        assert "robot.bag" in body and "t = 0.000 s" in body and "2 pairs within 15 ms" in body
        # the cloud is the registered depth in the colour camera: its pixels see the rig's true depth
        st = ui.state
        px = st.cloud.pixels
        truth = rig.colour[0].depth[px[:, 1], px[:, 0]]
        assert np.mean(np.abs(st.cloud.points[:, 2] - truth) < 0.01) > 0.93
        # click the middle of the largest object (known from the renderer; the recording has no labels)
        inst = rig.colour[0].instances[px[:, 1], px[:, 0]]
        obj = np.bincount(inst[inst > 0]).argmax()
        sel = np.flatnonzero(inst == obj)
        i = sel[np.argmin(np.linalg.norm(px[sel] - px[sel].mean(axis=0), axis=1))]
        for _ in range(3):
            tab.wait_camera()
            x, y = tab.canvas_xy(st.cloud.points[i])
            after = rec_studio.events.last_seq
            if tab.click_scene(x, y).data.get("hit") != "none":
                break
        rec_studio.events.wait("click", client_id=tab.cid, after=after, timeout=60)
        p = ui.state.prompt.points[0]
        assert rig.colour[0].instances[int(p[1]), int(p[0])] == obj
        masks = rec_studio.events.wait("masks", client_id=tab.cid, after=after, timeout=120)
        assert masks.data["models"] and all(a > 0 for a in masks.data["areas"].values())
        # the frame slider steps to the next pair and shows its timestamp
        after = rec_studio.events.last_seq
        thumb = tab.page.get_by_role("slider").first
        thumb.focus()
        thumb.press("ArrowRight")
        rec_studio.events.wait("cloud_sent", client_id=tab.cid, after=after, timeout=60)
        tab.page.wait_for_function("() => document.body.innerText.includes('t = 0.100 s')")
        assert ui.state.frame_index == 1
        tab.shot("e2e_recording")
    finally:
        tab.close()

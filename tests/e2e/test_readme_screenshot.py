"""The full-size screenshot of the README (tests/artifacts/studio_full.png; copied to docs/images/studio.png).

The studio as app.py builds it, on the demo data when it has been generated (datasets/demo, else one generated
640x480 clutter frame): one click on an object, the cloud coloured by the models' masks, the Compare tab open.
Kept apart from the small CI scenes of test_studio_browser.py.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import app
from backend.data.synthetic import generate
from repsam_ui.server import Studio, StudioConfig
from tests.e2e.conftest import Tab

pytestmark = [pytest.mark.browser, pytest.mark.slow]


DEMO = Path(__file__).resolve().parents[2] / "datasets"


def test_full_size_screenshot(tmp_path, browser):
    data = DEMO
    if not (DEMO / "demo" / "clutter" / "metadata.json").is_file():
        data = tmp_path / "data"
        generate("clutter", 1, data / "demo" / "clutter", seed=3, width=640, height=480)
    eng = app.build_engine(app.parse_args(["--data-root", str(data), "--workspace", str(tmp_path / "ws"),
                                           "--no-worker"]))
    studio = Studio(eng, port=0, config=StudioConfig())
    try:
        tab = Tab(studio, browser, width=1440, height=860)
        ui = tab.ui
        if ui.state.dataset != "demo/clutter":
            after = studio.events.last_seq
            ui.scene.dataset.value = "demo/clutter"
            studio.events.wait("cloud_sent", client_id=tab.cid, after=after, timeout=60)
        tab.wait_mounted("/rgbd_cam/image")
        st = ui.state
        px = st.cloud.pixels
        ids = st.frame.instances[px[:, 1], px[:, 0]]
        counts = np.bincount(ids[ids > 0])
        obj = int(np.argsort(counts)[-2]) if (counts > 0).sum() > 1 else int(counts.argmax())
        sel = np.flatnonzero(ids == obj)
        i = sel[np.argmin(np.linalg.norm(px[sel] - px[sel].mean(0), axis=1))]
        tab.wait_camera()
        after = studio.events.last_seq
        x, y = tab.canvas_xy(st.cloud.points[i])
        tab.click_scene(x, y)
        studio.events.wait("click", client_id=tab.cid, after=after, timeout=60)
        studio.events.wait("masks", client_id=tab.cid, after=after, timeout=300)
        ui.scene.color.value = "Model mask"
        studio.events.wait("colors", client_id=tab.cid, after=after, timeout=60,
                           where=lambda e: e.data["mode"] == "Model mask")
        tab.open_tab("Compare")
        tab.page.wait_for_function("() => document.body.innerText.includes('score')")
        tab.page.locator("text=Software WebGL").first.wait_for(timeout=30_000)
        tab.page.evaluate("() => document.querySelectorAll('[role=alert] button, .mantine-Notification-closeButton')"
                          ".forEach(b => b.click())")
        tab.page.wait_for_timeout(1500)
        tab.shot("studio_full")
        tab.close()
    finally:
        studio.stop()
        eng.close()

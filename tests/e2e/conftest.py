"""Real headless Chromium (the system's) driving a real studio on tiny synthetic data (160x120)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from backend.data.synthetic import generate
from repsam_ui import picking
from repsam_ui.scene_panel import CAMERA_WXYZ
from tests.helpers import SharedModels, make_engine, make_studio

CHROMIUM = Path("/usr/bin/chromium")
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"
CHROME_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--use-gl=angle", "--use-angle=swiftshader",
               "--enable-unsafe-swiftshader"]

pytestmark = pytest.mark.browser


@pytest.fixture(scope="session", autouse=True)
def _need_chromium():
    if not CHROMIUM.exists():
        pytest.skip("the browser tests need Debian's /usr/bin/chromium (apt-get install chromium)")


@pytest.fixture(scope="module")
def e2e_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("e2e")
    generate("tabletop", 2, root / "data" / "tabletop", seed=0, width=160, height=120)
    generate("transparent", 10, root / "data" / "transparent", seed=0, width=160, height=120)
    generate("natural", 4, root / "data" / "natural", seed=0, width=160, height=120)
    return root


@pytest.fixture(scope="session")
def e2e_models():
    """The browser tests' sam-tiny (with the shipped adapters), loaded once for every module's engine."""
    return SharedModels()


@pytest.fixture(scope="module")
def engine(e2e_root, e2e_models):
    ws = e2e_root / "ws"
    eng = make_engine(e2e_root / "data", ws, shared=e2e_models, extra_roots=(ws / "annotations",))
    eng.start_worker()
    yield eng
    eng.close()
    e2e_models.release()


@pytest.fixture(scope="module")
def studio(engine):
    s = make_studio(engine, job_poll_s=0.3)
    yield s
    s.stop()


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    pw = sync_playwright().start()
    b = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROME_ARGS)
    yield b
    b.close()
    pw.stop()


class Tab:
    """One browser page on the studio and the server-side UI it got."""

    def __init__(self, studio, browser, *, width=1000, height=640):
        self.studio = studio
        self.page = browser.new_page(viewport={"width": width, "height": height})
        self.page.set_default_timeout(60_000)
        after = studio.events.last_seq
        self.page.goto(studio.url)
        self.page.wait_for_function("() => !document.body.innerText.includes('Connecting...')")
        ev = studio.events.wait("connected", after=after, timeout=60)
        self.cid = ev.client_id
        self.ui = studio.clients[self.cid]
        studio.events.wait("cloud_sent", client_id=self.cid, after=after, timeout=60)

    def wait_mounted(self, name="/rgbd_cam/points"):
        self.page.wait_for_function(
            f"() => !!(window.__viserMutable && window.__viserMutable.nodeRefFromName['{name}'])")

    def wait_camera(self, timeout=30.0):
        """Until the browser reports the camera the studio placed (so screen projections are right)."""
        cam = self.ui.client.camera
        deadline = time.monotonic() + timeout
        last = None
        while time.monotonic() < deadline:
            now = (tuple(np.round(cam.position, 4)), tuple(np.round(cam.wxyz, 4)))
            if now == last and cam.image_width > 0:
                return cam
            last = now
            time.sleep(0.5)
        return cam

    def canvas_xy(self, p_cam, timeout=30.0):
        """Page (x, y) where a point of the cloud (camera frame) is drawn.

        Waits until the browser's camera shows the point: the camera the studio places on a scene switch can
        reach the browser after the default camera has already looked settled to `wait_camera`."""
        pw = picking.quat_to_matrix(CAMERA_WXYZ) @ np.asarray(p_cam, np.float64)
        deadline = time.monotonic() + timeout
        while True:
            cam = self.ui.client.camera
            scr, front = picking.project_to_screen(pw[None], cam.wxyz, cam.position, cam.fov, cam.aspect)
            if front[0] and np.all((scr[0] >= 0) & (scr[0] <= 1)):
                break
            assert time.monotonic() < deadline, f"the point {p_cam} never came into the browser camera's view"
            time.sleep(0.25)
        box = self.page.locator("canvas").first.bounding_box()
        return box["x"] + scr[0, 0] * box["width"], box["y"] + scr[0, 1] * box["height"]

    def click_scene(self, x, y, *, tries=4, wait_s=20.0):
        """A real left click on the canvas at page (x, y) that the studio received; the studio's event for it.

        The browser learns that the server listens for scene clicks by a message of its own; a click before it
        arrives is not sent (seen on a slow host), so wait for viser's click filter first. On a loaded host a
        click can still be lost between the browser and the server (no event at all, seen once in CI): the
        click is repeated until the studio reports its "scene_click" (recorded for every scene click, on the
        cloud, the image or nothing), at most `tries` times."""
        self.page.wait_for_function(
            "() => !!(window.__viserPointer && window.__viserPointer.hasSceneClickFilter())", timeout=60_000)
        for _ in range(tries):
            after = self.studio.events.last_seq
            self.page.mouse.click(x, y)
            try:
                return self.studio.events.wait("scene_click", client_id=self.cid, after=after, timeout=wait_s)
            except TimeoutError:
                continue
        raise AssertionError(f"the studio received none of {tries} clicks at page ({x:.0f}, {y:.0f})")

    def open_tab(self, name):
        self.page.get_by_role("tab", name=name).click()  # Mantine tabs switch on real pointer events

    def click_button(self, name):
        self.page.get_by_role("button", name=name).first.dispatch_event("click")

    def shot(self, name):
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        self.page.screenshot(path=str(ARTIFACTS / f"{name}.png"))

    def close(self):
        self.page.close()


@pytest.fixture
def open_tab(studio, browser):
    tabs = []

    def _open(**kw):
        t = Tab(studio, browser, **kw)
        tabs.append(t)
        return t

    yield _open
    for t in tabs:
        t.close()

"""Make the README's full-size studio screenshot (docs/images/studio.png) in real headless Chromium.

    .venv/bin/python scripts/make_screenshot.py [--out docs/images/studio.png]

The studio as app.py builds it, on the demo data when it has been generated (datasets/demo, else one generated
640x480 clutter frame in a temporary folder): one click on an object, the cloud coloured by the models' masks, the
Compare tab open. Needs Debian's /usr/bin/chromium and playwright (the dev extra), as the browser tests do; it
drives the page with their `Tab` helper (tests/e2e/conftest.py).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import app  # noqa: E402
from backend.data.synthetic import generate  # noqa: E402
from repsam_ui.server import Studio, StudioConfig  # noqa: E402
from tests.e2e.conftest import CHROME_ARGS, CHROMIUM, Tab  # noqa: E402

DEMO = ROOT / "datasets"


def shoot(out: Path, tmp: Path, browser) -> None:
    """Drive one studio tab to the README's state and save its screenshot to `out`."""
    data = DEMO
    if not (DEMO / "demo" / "clutter" / "metadata.json").is_file():
        data = tmp / "data"
        generate("clutter", 1, data / "demo" / "clutter", seed=3, width=640, height=480)
    eng = app.build_engine(app.parse_args(["--data-root", str(data), "--workspace", str(tmp / "ws"), "--no-worker"]))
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
        obj = int(np.argsort(counts)[-2]) if (counts > 0).sum() > 1 else int(counts.argmax())  # the 2nd-largest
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
        out.parent.mkdir(parents=True, exist_ok=True)
        tab.page.screenshot(path=str(out))
        tab.close()
    finally:
        studio.stop()
        eng.close()


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "images" / "studio.png", help="PNG to write")
    a = ap.parse_args(argv)
    if not CHROMIUM.exists():
        sys.exit(f"{CHROMIUM} is missing: apt-get install chromium")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw, tempfile.TemporaryDirectory() as tmp:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROME_ARGS)
        try:
            shoot(a.out, Path(tmp), browser)
        finally:
            browser.close()
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()

"""A newcomer's first click, end to end: `python app.py` started as a user starts it, the page opened in real
Chromium when the URL prints, one click on an object as soon as the page can take it -> every compared model's
mask (and the ground truth) is shown in the viewport, answered from the embeddings the warm start computed.

The page-side probes (clickable, masks shown) are the benchmark's own (`bench/bench_first_click.py`)."""

from __future__ import annotations

from pathlib import Path

import pytest

from bench.bench_first_click import CLICKABLE_JS, PROBE_JS, PROJECT_JS, App, _settle_camera, _timed_click, object_target

pytestmark = [pytest.mark.browser, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]


def test_app_started_as_a_user_does_shows_masks_on_the_first_click(e2e_root, browser, tmp_path):
    data = e2e_root / "data"
    target = object_target(data)
    assert target["dataset"] == "tabletop"  # the default frame: the first robotic domain found
    page = browser.new_page(viewport={"width": 1000, "height": 640})
    page.set_default_timeout(240_000)
    app = App(data, tmp_path / "ws", ["--no-worker", "--no-demo", "--max-points", "5000"])
    try:
        assert app.url_event.wait(120) and app.url, [s for _, s in app.lines]
        page.goto(app.url)
        page.wait_for_function(CLICKABLE_JS, polling=50)
        page.evaluate(PROBE_JS)
        _settle_camera(page)
        first = _timed_click(page, lambda: page.evaluate(PROJECT_JS, target["point_m"]), panels=4, timeout=240)
        panels = first["panels"]
        assert panels == ["/compare/ground-truth", "/compare/sam-tiny", "/compare/sam-tiny+lora",
                          "/compare/sam-tiny+repsam"], panels
        assert first["ms"] > 0
        # the warm start had embedded this frame: its embedding cache files exist on disk
        assert len(list((tmp_path / "ws" / "cache" / "embeddings").glob("*.safetensors"))) >= 3
    finally:
        page.close()
        rc = app.stop()
    assert rc == 0, [s for _, s in app.lines[-20:]]
    warm = [s for _, s in app.lines if "warm start" in s]  # the tab was held until the default view was warm
    assert warm and "the default view is ready" in warm[0], warm

"""The Jobs tab shows an experiment suite run as cell jobs: cells done / running / queued / failed, through the API."""

from __future__ import annotations

import time
from dataclasses import asdict, replace

from backend.study.suite import SUITES
from backend.study.suite_progress import SuiteProgress, format_progress


def _cell(ws, variant: str) -> dict:
    suite = replace(SUITES["smoke"], name="study")
    return {"suite": asdict(suite), "variant": variant, "domain": "toy", "seed": 42, "out": str(ws / "out"),
            "base": "sam-tiny@random"}


def test_progress_line_says_what_is_left():
    p = SuiteProgress(suite="paper", out="/o", total=305, done=5, running=2, queued=297, failed=1, retried=1,
                      cell_seconds=3600.0, eta_s=299 * 3600 / 2)
    assert format_progress(p) == "paper: 5/305 cells done, 2 running, 297 queued, 1 failed, 1 retried, ETA 149.5 h"


def test_jobs_tab_lists_the_suite(tmp_path):
    from backend.api import Engine, EngineConfig
    from repsam_ui.server import Studio, StudioConfig
    from tests.repsam_ui.fake_browser import FakeBrowser

    (tmp_path / "data").mkdir()
    engine = Engine(EngineConfig(data_root=tmp_path / "data", workspace=tmp_path / "ws", models=("random:sam-tiny",)))
    ids = [engine.queue.submit("experiment_cell", _cell(tmp_path, v)) for v in ("zero-shot", "lora", "repsam")]
    engine.cancel_job(ids[0])
    [p] = engine.suite_progress()
    assert (p["suite"], p["total"], p["queued"], p["failed"], p["done"]) == ("study", 3, 2, 1, 0)
    studio = Studio(engine, port=0, config=StudioConfig(job_poll_s=0.2, max_display_points=5000))
    b = FakeBrowser(studio.port)
    try:
        ev = studio.events.wait("connected", timeout=30)
        ui = studio.clients[ev.client_id]
        deadline = time.monotonic() + 20
        while not ui.jobs.suites.visible and time.monotonic() < deadline:
            time.sleep(0.1)
        assert ui.jobs.suites.visible
        assert "study: 0/3 cells done, 0 running, 2 queued, 1 failed, ETA after the first cell" in ui.jobs.suites.content
    finally:
        b.close()
        studio.stop()
        engine.close()

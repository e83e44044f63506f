"""Fixtures of the studio tests: tiny real datasets, a real engine and studio on a free port, fake browsers."""

from __future__ import annotations

import pytest

from backend.api import Engine, EngineConfig
from backend.data.synthetic import generate
from repsam_ui.server import Studio, StudioConfig
from tests.repsam_ui.fake_browser import FakeBrowser


@pytest.fixture(scope="session")
def data_root(tmp_path_factory):
    """Two tiny synthetic domains (160x120, 2 frames each): an OCID-layout tabletop and a repsam transparent."""
    root = tmp_path_factory.mktemp("data")
    generate("tabletop", 2, root / "tabletop", seed=0, width=160, height=120)
    generate("transparent", 2, root / "transparent", seed=0, width=160, height=120)
    return root


@pytest.fixture
def engine(data_root, tmp_path):
    eng = Engine(EngineConfig(data_root=data_root, workspace=tmp_path / "ws"))
    yield eng
    eng.close()


@pytest.fixture
def studio(engine):
    s = Studio(engine, port=0, config=StudioConfig(job_poll_s=0.2, max_display_points=5000))
    yield s
    s.stop()


@pytest.fixture
def connect(studio):
    """connect() -> (FakeBrowser, ClientUI) once the tab's first frame has been sent."""
    browsers = []

    def _connect():
        after = studio.events.last_seq
        b = FakeBrowser(studio.port)
        browsers.append(b)
        ev = studio.events.wait("connected", after=after, timeout=30)
        studio.events.wait("cloud_sent", client_id=ev.client_id, after=after, timeout=30)
        return b, studio.clients[ev.client_id]

    yield _connect
    for b in browsers:
        b.close()

"""Fixtures of the studio tests: tiny real datasets, a real engine and studio on a free port, fake browsers.

The engines of one session share one sam-tiny (adapters attached once) and one on-disk embedding cache
(tests/helpers.py); a test that must see embeddings computed asks for `fresh_embeddings`."""

from __future__ import annotations

import pytest

from backend.data.synthetic import generate
from tests.helpers import SharedModels, make_engine, make_studio
from tests.repsam_ui.fake_browser import FakeBrowser


@pytest.fixture(scope="session")
def data_root(tmp_path_factory):
    """Two tiny synthetic domains (160x120, 2 frames each): an OCID-layout tabletop and a repsam transparent."""
    root = tmp_path_factory.mktemp("data")
    generate("tabletop", 2, root / "tabletop", seed=0, width=160, height=120)
    generate("transparent", 2, root / "transparent", seed=0, width=160, height=120)
    return root


@pytest.fixture(scope="session")
def shared_models():
    return SharedModels()


@pytest.fixture(scope="session")
def shared_embeddings(tmp_path_factory):
    """The image embeddings of `data_root`'s frames, computed by the first engine that needs each."""
    return tmp_path_factory.mktemp("embeddings")


@pytest.fixture
def fresh_embeddings():
    """Ask for it (a test of what is computed when) to give the test's engine an empty embedding cache."""
    return True


@pytest.fixture
def engine(request, data_root, tmp_path, shared_models, shared_embeddings):
    shared = None if "fresh_embeddings" in request.fixturenames else shared_embeddings
    eng = make_engine(data_root, tmp_path / "ws", shared=shared_models, embeddings=shared)
    yield eng
    eng.close()
    shared_models.release()


@pytest.fixture
def studio(engine):
    s = make_studio(engine, job_poll_s=0.2, max_display_points=5000)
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

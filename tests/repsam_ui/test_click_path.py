"""One way through a click: the panels talk only through the tab's `Viewport`, a click reaches the viewport
panels in at most 8 project functions, the engine scores the masks inside `segment` (no `score_mask` per model),
and each model's mask is overlaid once, the same pixels in the scene image, the columns and the panels.

A real studio (viser server, engine with sam-tiny and its shipped adapters) and a client over the websocket; a
profiler on every thread follows the click (tests/repsam_ui/click_trace.py)."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

from backend.api import Engine, EngineConfig
from backend.data.synthetic import generate
from repsam_ui import picking
from repsam_ui.server import Studio, StudioConfig
from repsam_ui.viewport import CAMERA_WXYZ
from tests.repsam_ui.click_trace import ClickTrace
from tests.repsam_ui.fake_browser import FakeBrowser

UI = Path(__file__).resolve().parents[2] / "repsam_ui"


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
    return names


def test_panels_reach_each_other_only_through_the_viewport():
    scene, compare = _imports(UI / "scene_panel.py"), _imports(UI / "compare_panel.py")
    assert "repsam_ui.viewport" in scene and "repsam_ui.viewport" in compare
    assert not {"repsam_ui.compare_panel", "repsam_ui.compare_view"} & scene
    assert not {"repsam_ui.scene_panel", "repsam_ui.compare_view"} & compare
    for f in UI.glob("*.py"):  # viser types appear in the UI (typed handles)
        if f.stem in ("viewport", "scene_panel", "compare_panel", "compare_view", "client_ui"):
            assert "viser." in f.read_text(), f"{f.name} names no viser type"


@pytest.fixture
def traced(tmp_path):
    """(trace, studio, browser, ClientUI) of a studio built with the profiler on, its first frame embedded."""
    generate("tabletop", 1, tmp_path / "data" / "tabletop", seed=0, width=160, height=120)
    trace = ClickTrace()
    trace.start()
    engine = Engine(EngineConfig(data_root=tmp_path / "data", workspace=tmp_path / "ws"))
    studio = Studio(engine, port=0, config=StudioConfig(max_display_points=5000))
    b = FakeBrowser(studio.port)
    try:
        cid = studio.events.wait("connected", timeout=60).client_id
        studio.events.wait("embeddings_ready", client_id=cid, timeout=300)
        yield trace, studio, b, studio.clients[cid]
    finally:
        trace.stop()
        b.close()
        studio.stop()
        engine.close()


@pytest.mark.slow
def test_a_click_reaches_the_panels_in_eight_hops_scored_and_drawn_once(traced):
    trace, studio, b, ui = traced
    st = ui.state
    px = st.cloud.pixels
    on = np.flatnonzero(st.frame.instances[px[:, 1], px[:, 0]] > 0)
    point = st.cloud.points[on[len(on) // 2]].astype(np.float64)
    after = studio.events.last_seq
    trace.recording = True
    b.click_scene((0, 0, 0), picking.quat_to_matrix(CAMERA_WXYZ) @ point)
    masks = studio.events.wait("masks", client_id=ui.client.client_id, after=after, timeout=300)
    trace.recording = False
    models = masks.data["models"]
    assert len(models) == 3 and all(masks.data["cache_hits"].values())

    chain = trace.chain
    assert chain[0].endswith("Viewport.on_click") and chain[-1].endswith("CompareView.show"), chain
    assert len(set(chain)) <= 8, "\n".join(chain)
    assert trace.count("InteractiveMixin.segment") == 1  # one engine call for every model ...
    assert trace.count("score_mask") == 0  # ... that brings the scores along
    assert all(r.metrics is not None and 0 <= r.metrics["iou"] <= 1 for r in st.results.values())
    assert trace.count("colors.overlay_mask") == len(models) + 1  # each model once, and the ground truth

    # the one overlay is the scene image, the column tile and the panel (panels of small frames are upscaled)
    first = models[0]
    scene_img = ui.viewport.image_handle.image
    panel = ui.viewport.panels._handles[first].image
    f = panel.shape[1] // scene_img.shape[1]
    body = panel[panel.shape[0] - scene_img.shape[0] * f:]
    np.testing.assert_array_equal(body[::f, ::f], scene_img)
    assert not np.array_equal(scene_img, st.frame.rgb)  # the mask and the prompt are on it

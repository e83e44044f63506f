"""The studio's warm start (`repsam_ui.startup`): it embeds exactly the frame and models a new tab opens, under
the keys the tab's click asks for, and a failure there costs only the head start."""

from __future__ import annotations

import subprocess
import threading
import sys
from pathlib import Path

import numpy as np
import pytest

from backend.api import Engine, EngineConfig, ModelEntry
from repsam_ui.server import Studio, StudioConfig
from repsam_ui.startup import WarmStart, default_dataset, default_models, object_pixel

ROOT = Path(__file__).resolve().parents[2]


def _entry(name: str, kind: str) -> ModelEntry:
    return ModelEntry(name=name, label=name, kind=kind, pretrained=True, description="", base="sam-tiny")


def test_default_dataset_skips_the_natural_source_domain():
    assert default_dataset(["demo/bin", "demo/clutter", "demo/natural"]) == "demo/bin"
    assert default_dataset(["demo/natural", "demo/tabletop"]) == "demo/tabletop"
    assert default_dataset(["natural"]) == "natural"  # nothing else: the natural one is still a dataset
    assert default_dataset([]) is None


def test_default_models_are_zero_shot_lora_and_repsam_among_the_first_six():
    cat = [_entry("sam-tiny", "zero-shot"), _entry("sam-tiny+lora", "lora"), _entry("sam-tiny+repsam", "repsam"),
           _entry("sam-tiny+repsam-rgb", "repsam-rgb"), _entry("run:a", "run")]
    assert default_models(cat) == ["sam-tiny", "sam-tiny+lora", "sam-tiny+repsam"]
    late = [_entry(f"run:{i}", "run") for i in range(6)] + [_entry("sam-tiny", "zero-shot")]
    assert default_models(late) == ["run:0"]  # none of the default kinds in the first six: the first entry
    assert default_models([]) == []


def test_object_pixel_lies_on_the_largest_object(data_root):
    from backend.data import open_dataset

    f = open_dataset(data_root / "tabletop")[0]
    x, y = object_pixel(f)
    ids, counts = np.unique(f.instances[f.instances > 0], return_counts=True)
    assert f.instances[int(y), int(x)] == ids[np.argmax(counts)]


@pytest.mark.slow
def test_the_warm_start_embeds_what_the_first_click_asks_for(studio, engine, connect):
    """After the warm start, a new tab's frame and models are embedded (memory and disk) and its first click is
    answered from that cache: the warm start's keys are the click's keys."""
    warm = WarmStart(studio).start()
    assert warm.ready.wait(300) and warm.error is None, warm.error
    assert list(warm.steps) == ["catalogue", "models", "embeddings", "decode"]
    disk = sorted(engine.embedding_cache_dir.glob("*.safetensors"))
    assert len(disk) >= len(warm.models) == 3
    _, ui = connect()
    assert (ui.state.dataset, ui.state.frame_index) == (warm.dataset, 0)
    assert ui.state.selected_models == warm.models
    assert all(engine.is_embedded(ui.state.frame, m) for m in warm.models)
    after = studio.events.last_seq
    ui.viewport.add_point(*object_pixel(ui.state.frame), positive=True)
    masks = studio.events.wait("masks", client_id=ui.client.client_id, after=after, timeout=120)
    assert masks.data["models"] == warm.models
    assert all(masks.data["cache_hits"].values()), masks.data["cache_hits"]
    assert all(a > 0 for a in masks.data["areas"].values())


@pytest.mark.slow
def test_a_failing_warm_start_is_reported_and_leaves_the_studio_running(data_root, tmp_path):
    eng = Engine(EngineConfig(data_root=data_root, workspace=tmp_path / "ws", models=(str(tmp_path / "no.pth"),)))
    s = Studio(eng, port=0, config=StudioConfig(max_display_points=5000))
    try:
        warm = WarmStart(s).start()
        assert warm.wait(120)
        assert warm.error is not None and "no.pth" in str(warm.error)
        assert "embeddings" not in warm.steps and warm.dataset == "tabletop"
        assert s.server.get_port() > 0
    finally:
        s.stop()
        eng.close()


def test_app_imports_no_torch_before_its_url():
    """What runs before the URL prints (app.py's imports, the engine's facade, the studio) needs no torch: the warm
    start imports it while the page loads."""
    code = ("import sys, app, backend.api, repsam_ui.server, repsam_ui.startup; "
            "print(sorted(m for m in ('torch', 'transformers', 'peft') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_held_tabs_are_built_once_ready_or_after_the_timeout(studio):
    """`Studio.hold_new_tabs`: a page that connects meanwhile gets its UI when the event is set; with a timeout
    that passes first, it gets it anyway."""
    from tests.repsam_ui.fake_browser import FakeBrowser

    ready = threading.Event()
    studio.hold_new_tabs(ready, timeout_s=60)
    after = studio.events.last_seq
    b = FakeBrowser(studio.port)
    try:
        with pytest.raises(TimeoutError):
            studio.events.wait("connected", after=after, timeout=1.0)
        ready.set()
        held = studio.events.wait("held", after=after, timeout=30)
        assert held.data["ready"] and held.data["ms"] >= 900
        studio.events.wait("connected", after=after, timeout=30)
    finally:
        b.close()
    studio.hold_new_tabs(threading.Event(), timeout_s=0.5)
    after = studio.events.last_seq
    b = FakeBrowser(studio.port)
    try:
        held = studio.events.wait("held", after=after, timeout=30)
        assert not held.data["ready"]
        studio.events.wait("connected", after=after, timeout=30)
    finally:
        b.close()

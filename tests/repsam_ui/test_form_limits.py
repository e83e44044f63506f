"""A client that bypasses the form's limits over the websocket gets the engine's ConfigError, and nothing is
queued (issue 35, item 10): the engine checks what the UI limits."""

from __future__ import annotations

import pytest

from tests.helpers import wait_until


@pytest.mark.parametrize("panel, field, button, value, named", [
    ("jobs", "cka_images", "cka_btn", 1e9, "n_images"),
    ("jobs", "cka_seeds", "cka_btn", 1e6, "seeds"),
    ("failures", "new_max", "run_btn", 1e12, "max_frames"),
    ("jobs", "max_frames", "launch_btn", 1e12, "max_train_frames"),
])
def test_sizes_beyond_the_form_are_refused_by_the_engine(connect, studio, engine, panel, field, button, value, named):
    b, ui = connect()
    handle = getattr(getattr(ui, panel), field)
    b.set_value(handle, value)  # what a modified browser sends: viser's number limits are the browser's only
    wait_until(lambda: handle.value == value, timeout=10, interval=0.02, what=f"the server to get {field}")
    assert handle.value == value
    after = studio.events.last_seq
    ui.jobs.cka_source.value, ui.jobs.cka_target.value = "tabletop", "transparent"
    if panel == "jobs" and button == "launch_btn":
        ui.jobs.method.value = "lora"  # needs no CKA report
    b.set_value(getattr(getattr(ui, panel), button), True)  # the click, over the websocket too
    ev = studio.events.wait("error", client_id=ui.client.client_id, after=after, timeout=30)
    assert ev.data["type"] == "ConfigError" and named in ev.data["message"]
    assert engine.jobs() == []

"""The fine-tune form's job config is one the engine's FinetuneConfig accepts, and run names say what ran."""

from __future__ import annotations

import pytest

from backend.training.config import FinetuneConfig
from repsam_ui.jobs_panel import finetune_config, method_defaults, run_name


def test_form_config_validates_and_carries_every_choice():
    fc = finetune_config(method="repsam", dataset="/data/demo/transparent", steps=50, epochs=None,
                         depth_fusion=True, edge_loss=True, edge_lambda=0.25, ranks={0: 16, 1: 8, 2: 4},
                         max_frames=10, run_name="repsam-depth-transparent-0101-000000")
    assert FinetuneConfig.from_dict(fc.to_dict()) == fc  # what the job store keeps reads back the same
    assert fc.adapter.method == "repsam" and fc.adapter.ranks == {0: 16, 1: 8, 2: 4}
    assert fc.depth.enabled and fc.loss.edge_weight == 0.25 and fc.steps == 50 and fc.epochs is None
    assert fc.max_train_frames == 10 and fc.dataset == "/data/demo/transparent"
    assert fc.resolved_run_name == "repsam-depth-transparent-0101-000000"
    off = finetune_config(method="lora", dataset="toy", steps=3, epochs=2, depth_fusion=False, edge_loss=False,
                          edge_lambda=0.5)
    assert off.loss.edge_weight == 0.0 and off.epochs == 2 and not off.depth.enabled and off.adapter.ranks is None


def test_run_names_are_plain_folder_names():
    assert run_name("lora", "/d/demo/transparent", depth_fusion=False, when=0).startswith("lora-transparent-")
    n = run_name("repsam", "/ws/annotations/bench one/export", depth_fusion=True, when=0)
    assert n.startswith("repsam-depth-session-bench-one-") and "/" not in n
    FinetuneConfig(run_name=n)  # accepted as a run folder name


def test_method_defaults_follow_the_method():
    assert method_defaults("repsam", has_depth=True) == {"depth_fusion": True, "show_ranks": True}
    assert method_defaults("repsam", has_depth=False)["depth_fusion"] is False
    assert method_defaults("lora", has_depth=True) == {"depth_fusion": False, "show_ranks": False}


def test_repsam_without_a_report_of_its_model_offers_the_analysis(tmp_path):
    from backend.api import Engine, EngineConfig, MissingReportError
    from backend.data.synthetic import generate
    from repsam_ui.server import Studio, StudioConfig
    from tests.repsam_ui.fake_browser import FakeBrowser

    generate("transparent", 1, tmp_path / "data" / "transparent", seed=0, width=160, height=120)
    engine = Engine(EngineConfig(data_root=tmp_path / "data", workspace=tmp_path / "ws", models=("random:sam-tiny",), shipped_reports=True))
    studio = Studio(engine, port=0, config=StudioConfig(job_poll_s=0.2, max_display_points=5000))
    b = FakeBrowser(studio.port)
    try:
        ev = studio.events.wait("connected", timeout=30)
        ui = studio.clients[ev.client_id]
        d = studio.events.wait("launch_defaults", client_id=ev.client_id, timeout=30)
        assert d.data["method"] == "repsam" and d.data["depth_fusion"] and ui.jobs.depth.value  # it has depth
        ui.jobs.method.value = "lora"
        d = studio.events.wait("launch_defaults", client_id=ev.client_id, after=d.seq, timeout=30)
        assert d.data["method"] == "lora" and not ui.jobs.depth.value and not ui.jobs.strategy.visible
        ui.jobs.method.value = "repsam"
        studio.events.wait("launch_defaults", client_id=ev.client_id, after=d.seq, timeout=30)
        assert any(r.model == "sam-tiny" for r in engine.cka_reports())  # another model's: must not be used
        with pytest.raises(MissingReportError, match="random:sam-tiny"):
            ui.jobs.launch_finetune()
        assert ui.jobs.need_cka_btn.visible and engine.jobs() == []
        after = studio.events.last_seq
        b.set_value(ui.jobs.need_cka_btn, True)
        sub = studio.events.wait("job_submitted", client_id=ev.client_id, after=after, timeout=30)
        assert sub.data["kind"] == "cka" and sub.data["config"]["model"] == "random:sam-tiny"
    finally:
        b.close()
        studio.stop()
        engine.close()

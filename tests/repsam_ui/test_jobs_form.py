"""The fine-tune form's job config is one the engine's FinetuneConfig accepts, and run names say what ran."""

from __future__ import annotations

import pytest

from backend.training.config import FinetuneConfig
from repsam_ui.jobs_panel import finetune_config, run_name


def test_form_config_validates_and_carries_every_choice():
    cfg = finetune_config(method="repsam", dataset="/data/demo/transparent", workspace="/ws", steps=50, epochs=None,
                          depth_fusion=True, edge_loss=True, edge_lambda=0.25, ranks={0: 16, 1: 8, 2: 4},
                          max_frames=10, run_name="repsam-depth-transparent-0101-000000")
    fc = FinetuneConfig.from_dict(cfg)
    assert fc.adapter.method == "repsam" and fc.adapter.ranks == {0: 16, 1: 8, 2: 4}
    assert fc.depth.enabled and fc.loss.edge_weight == 0.25 and fc.steps == 50 and fc.epochs is None
    assert fc.max_train_frames == 10 and fc.dataset == "/data/demo/transparent"
    assert fc.resolved_run_name == "repsam-depth-transparent-0101-000000"
    off = FinetuneConfig.from_dict(finetune_config(method="lora", dataset="toy", workspace="/ws", steps=3, epochs=2,
                                                   depth_fusion=False, edge_loss=False, edge_lambda=0.5))
    assert off.loss.edge_weight == 0.0 and off.epochs == 2 and not off.depth.enabled and off.adapter.ranks is None


def test_run_names_are_plain_folder_names():
    assert run_name("lora", "/d/demo/transparent", depth_fusion=False, when=0).startswith("lora-transparent-")
    n = run_name("repsam", "/ws/annotations/bench one/export", depth_fusion=True, when=0)
    assert n.startswith("repsam-depth-session-bench-one-") and "/" not in n
    FinetuneConfig(run_name=n)  # accepted as a run folder name


def test_repsam_without_a_report_says_what_to_do(tmp_path):
    from backend.api import Engine, EngineConfig
    from repsam_ui.server import Studio, StudioConfig

    engine = Engine(EngineConfig(data_root=tmp_path, workspace=tmp_path / "ws", models=("random:sam-tiny",),
                                 shipped_reports=False))
    studio = Studio(engine, port=0, config=StudioConfig(job_poll_s=0.2, max_display_points=5000))
    try:
        assert engine.cka_reports() == []
        with pytest.raises(ValueError, match="CKA report"):
            studio.rank_plan("regimes")
    finally:
        studio.stop()
        engine.close()

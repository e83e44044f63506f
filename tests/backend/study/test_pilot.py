"""The study's pilot on a tiny generated domain: curves per (method, seed), the budget rule, resume."""

from __future__ import annotations

import json

from backend.data.synthetic.generate import generate
from backend.study.pilot import PilotConfig, _same_run, choose_budget, run_pilot


def test_budget_rule_needs_every_seed_above_the_spread():
    curves = {"d": {"ctl": {1: {10: 0.50, 20: 0.52}, 2: {10: 0.52, 20: 0.53}},
                    "ad": {1: {10: 0.53, 20: 0.60}, 2: {10: 0.51, 20: 0.61}}}}
    got = choose_budget(curves, control="ctl", adapter="ad")
    assert got["step"] == 20  # at 10 one seed loses; at 20 both gain > 0.02 spread
    assert not got["per_step"][10]["d"]["clear"] and got["per_step"][20]["d"]["gain_min"] > 0.07
    assert choose_budget({"d": {"ctl": curves["d"]["ctl"], "ad": curves["d"]["ctl"]}}, control="ctl",
                         adapter="ad")["step"] is None


def test_pilot_writes_curves_and_resumes(tmp_path):
    generate("bin", 6, tmp_path / "data" / "bin", seed=0, width=96, height=72, splits=(0.5, 0.25, 0.25))
    cfg = PilotConfig(domains=("bin",), seeds=(42, 123), steps=(2, 3), warmup=1, batch_images=1,
                      prompts_per_image=2, max_val_frames=2, weights="random", image_size=128)
    logs = []
    res = run_pilot(cfg, data_root=tmp_path / "data", out=tmp_path / "pilot", log=logs.append)
    curves = sorted((tmp_path / "pilot" / "curves").glob("*.json"))
    assert len(curves) == 4 and len(logs) == 4
    one = json.loads(curves[0].read_text())
    assert [p["step"] for p in one["curve"]] == [2, 3] and one["base"] == "random:sam-tiny@128px"
    assert set(res["curves"]["bin"]) == {"decoder-only", "lora"} and "step" in res["choice"] and res["complete"]
    assert "Chosen budget" in (tmp_path / "pilot" / "pilot.md").read_text() or \
        "No step" in (tmp_path / "pilot" / "pilot.md").read_text()
    logs.clear()
    run_pilot(cfg, data_root=tmp_path / "data", out=tmp_path / "pilot", log=logs.append)
    assert logs == []  # every curve was already there: nothing retrained


def test_a_curve_is_the_same_run_wherever_its_folders_are_named_from():
    from backend.training.config import AdapterConfig, FinetuneConfig

    a = FinetuneConfig(workspace="/abs/pilot/work", dataset="/abs/study/tabletop",
                       adapter=AdapterConfig(method="lora", rank=8, vera_rank=256)).to_dict()
    b = FinetuneConfig(workspace="rel/pilot/work", dataset="datasets/study/tabletop",
                       adapter=AdapterConfig(method="lora", rank=8)).to_dict()
    assert _same_run(a) == _same_run(b)  # paths and another method's knob do not make another run
    assert _same_run(a) != _same_run({**b, "lr": 1e-3})
    assert _same_run(a) != _same_run({**b, "adapter": {**b["adapter"], "rank": 4}})


def test_the_adapters_encoder_rate_is_its_own_and_every_decoder_trains_at_the_controls():
    from pathlib import Path

    from backend.study.pilot import _finetune_config

    cfg = PilotConfig(lr=3e-4, adapter_lr=1e-3)
    ctl = _finetune_config(cfg, "d", Path("d"), "decoder-only", 42, Path("w"))
    ad = _finetune_config(cfg, "d", Path("d"), "lora", 42, Path("w"))
    assert (ctl.lr, ctl.decoder_lr) == (3e-4, None)
    assert (ad.lr, ad.decoder_lr) == (1e-3, 3e-4)  # the study's rule: decoder at the control's rate
    same = _finetune_config(PilotConfig(lr=3e-4), "d", Path("d"), "lora", 42, Path("w"))
    assert (same.lr, same.decoder_lr) == (3e-4, None)
    import pytest

    from backend.errors import ConfigError
    with pytest.raises(ConfigError, match="adapter_lr"):
        PilotConfig(adapter_lr=2.0)

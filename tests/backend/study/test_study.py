"""The study's design (issue 22): its rows, suite validation, steps from the pilot, faithful baseline configs,
the test-split floor, and the lr stage (chosen on validation, resumable, recorded)."""

from __future__ import annotations

import json
from dataclasses import asdict, replace
from types import SimpleNamespace

import pytest

from backend.errors import ConfigError, DatasetError
from backend.study.plans import domain_plans
from backend.study.suite import SUITES, SuiteConfig, cell_adapter, cell_config, variants
from backend.study.stages import compact_eval, select_learning_rates, suite_from_pilot

SHAPES = [[(128, 384), (128, 128)]] * 12  # sam-tiny's attn.qkv / attn.proj
PLANS = {"shapes": SHAPES, "budget": 86016,
         "plans": {"regimes": {b: (16 if b < 4 else 8 if b < 8 else 4) for b in range(12)},
                   "inverted": {b: (4 if b < 4 else 8 if b < 8 else 16) for b in range(12)},
                   "random": {b: (8 if b % 3 else 16) for b in range(12)}}}


def test_study_is_the_default_suite_and_round_trips():
    from backend.study.experiments import build_parser

    assert build_parser().parse_args([]).suite == "study"
    s = SUITES["study"]
    assert s.seeds == (42, 123, 456, 789, 1024) and set(s.domains) >= {"textureless", "tabletop", "transparent"}
    assert s.max_eval_frames is None and s.min_test_frames >= 40 and s.eval_split == "test"
    assert SuiteConfig(**json.loads(json.dumps(asdict(s)))) == s  # suite.json gives it back


def test_study_rows():
    rows = {v.label: v for v in variants(design="study", main_methods=SUITES["study"].main_methods)}
    main_rows = {k for k, v in rows.items() if "main" in v.tables}
    assert main_rows == {"zero-shot", "decoder-only", "LoRA r 8", "LoRA at plan budget", "repsam-rgb", "ranks: inverted", "ranks: shuffled",
                         "ranks: proportional", "dora", "adalora", "vera", "bottleneck-adapter", "full",
                         "sam-adapter-chen"}
    assert all(not rows[k].depth and rows[k].edge_weight == 0 for k in main_rows)  # only the encoder differs
    abl = {k: v for k, v in rows.items() if "main" not in v.tables}
    assert {(v.depth, v.edge_weight) for v in abl.values()} == {(True, 0.0), (False, 0.5), (True, 0.5), (True, 0.25),
                                                                 (True, 1.0)}
    assert rows["ranks: shuffled"].strategy == "random" and rows["LoRA r 8"].rank == 8
    assert rows["LoRA at plan budget"].method == "lora" and rows["LoRA at plan budget"].rank is None  # matched


@pytest.mark.parametrize("bad, match", [
    (dict(max_eval_frames=24), "caps the test split"),
    (dict(keep_adapter_seed=7), "keep_adapter_seed"),
    (dict(lr_domains=("bin",)), "lr_domains"),
    (dict(lr_grid=(0.0,)), "lr_grid"),
    (dict(design="fancy"), "design"),
    (dict(keep_rows=("vera",)), "keep_rows"),
])
def test_suite_validation(bad, match):
    with pytest.raises(ConfigError, match=match):
        replace(SUITES["study"], **bad)


def test_baselines_in_their_own_configuration():
    suite = SUITES["study"]
    rows = {v.label: v for v in variants(design="study", main_methods=suite.main_methods)}
    vera = cell_adapter(suite, rows["vera"], PLANS)
    assert vera.method == "vera" and vera.vera_rank is None  # own config: min(256, width) = 128 at build
    assert cell_adapter(suite, rows["LoRA r 8"], PLANS).rank == 8
    assert cell_adapter(suite, rows["ranks: inverted"], PLANS).ranks == PLANS["plans"]["inverted"]
    from backend.models.adapters import encoder_params

    dora = cell_adapter(suite, rows["dora"], PLANS)  # matched to the RepSAM plan's budget
    assert abs(encoder_params(dora, SHAPES) - PLANS["budget"]) < 12 * 768
    lora = cell_adapter(suite, rows["LoRA at plan budget"], PLANS)  # uniform, at the plan's own budget
    assert lora.method == "lora" and not lora.ranks and abs(encoder_params(lora, SHAPES) - PLANS["budget"]) < 12 * 768
    cfg, safe = cell_config(suite, rows["ranks: shuffled"], "tabletop", "/d", 42, PLANS, "/w",
                            lrs={"repsam": {"lr": 3e-4}})
    assert cfg.lr == 3e-4 and cfg.val_split == "test" and cfg.max_val_frames is None and "/" not in safe
    assert cell_config(suite, rows["dora"], "tabletop", "/d", 42, PLANS, "/w")[0].lr == suite.lr


def test_steps_from_the_pilot(tmp_path):
    from backend.data.imageio import write_json

    p = tmp_path / "pilot.json"
    write_json(p, {"choice": {"step": 200, "rule": "smallest step where lora beats decoder-only"}})
    s = suite_from_pilot(SUITES["study"], p)
    assert s.steps == 200 and str(p) in s.steps_source and "lora beats" in s.steps_source
    over = suite_from_pilot(SUITES["study"], p, steps=50)
    assert over.steps == 50 and "given over the pilot" in over.steps_source and "choice of 200" in over.steps_source
    write_json(p, {"choice": {"step": None, "rule": "r"}})
    with pytest.raises(ConfigError, match="chose no budget.*--steps N"):
        suite_from_pilot(SUITES["study"], p)
    anyway = suite_from_pilot(SUITES["study"], p, steps=50)  # the user's budget, and the record of why
    assert anyway.steps == 50 and "chose no budget" in anyway.steps_source and "cannot be read" in anyway.steps_source
    with pytest.raises(ConfigError, match="run the pilot"):
        suite_from_pilot(SUITES["study"], tmp_path / "none.json")
    write_json(p, {"complete": False, "choice": {"step": 200, "rule": "r"}})
    with pytest.raises(ConfigError, match="still running"):
        suite_from_pilot(SUITES["study"], p)
    write_json(p, {"config": {"image_size": 384, "batch_images": 1}, "choice": {"step": 200, "rule": "r"}})
    with pytest.raises(ConfigError, match="image_size=384 but the suite trains with image_size=256"):
        suite_from_pilot(SUITES["study"], p)


def test_the_study_runs_at_256_px_and_records_it_in_every_identity(tmp_path):
    from dataclasses import replace

    from backend.study.suite import base_identity

    suite = SUITES["study"]
    assert suite.image_size == 256 and suite.batch_images == 1
    rows = {v.label: v for v in variants(main_methods=suite.main_methods, design="study")}
    cfg, _ = cell_config(suite, rows["dora"], "tabletop", "/d", 42, PLANS, "/w")
    assert cfg.image_size == 256
    assert base_identity(replace(suite, weights="random")) == "random:sam-tiny@256px"


def test_a_test_split_below_the_floor_is_refused(tmp_path):
    suite = replace(SUITES["smoke"], min_test_frames=40, max_eval_frames=None)  # the toy test split has 8
    with pytest.raises(DatasetError, match="fewer than the suite's min_test_frames=40"):
        domain_plans(suite, "toy", "toy", tmp_path, {"regimes"})


def test_only_the_chosen_seed_and_rows_keep_their_adapters(tmp_path):
    from backend.study.stages import keep_cell_adapter

    run = tmp_path / "run"
    (run / "adapter").mkdir(parents=True)
    (run / "config.json").write_text("{}")
    (run / "checkpoint.pt").write_bytes(b"x")
    suite = SUITES["study"]  # keeps LoRA r 8 and RepSAM-RGB of seed 42
    kept = keep_cell_adapter(suite, run, tmp_path / "out", "LoRA_r_8__tabletop__s42", 42)
    assert kept is not None and (kept / "config.json").exists() and not (kept / "checkpoint.pt").exists()
    assert keep_cell_adapter(suite, run, tmp_path / "out", "LoRA_r_8__tabletop__s123", 123) is None
    assert keep_cell_adapter(suite, run, tmp_path / "out", "vera__tabletop__s42", 42) is None


def test_compact_eval_keeps_instances_and_frames():
    ev = {"datasets": {"d": {"point": {"miou": 0.5}, "per_instance": {"point_iou": [0.123456], "box_iou": [0.5],
                                                                       "frame": [0]}}}}
    ds = compact_eval(ev)["datasets"]["d"]
    assert "per_instance" not in ds and ds["instances"] == {"frame": [0], "point_iou": [0.1235], "box_iou": [0.5]}


def test_lr_stage_picks_the_best_validation_lr_resumes_and_never_reads_test(tmp_path, monkeypatch):
    import backend.training.trainer as trainer

    calls = []

    def fake_finetune(cfg, **_):  # validation mIoU peaks at 1e-3 for decoder-only and at 1e-4 for repsam
        calls.append(cfg)
        best = 1e-3 if cfg.adapter.method == "decoder-only" else 1e-4
        m = 0.5 - abs(cfg.lr - best)
        (tmp_path / "runs" / cfg.run_name).mkdir(parents=True)
        return SimpleNamespace(metrics={"eval": {"overall": {"point": {"miou": m}, "box": {"miou": m}}}},
                               run_dir=tmp_path / "runs" / cfg.run_name, completed=True)

    monkeypatch.setattr(trainer, "finetune", fake_finetune)
    import backend.study.plans as plans_mod

    monkeypatch.setattr(plans_mod, "domain_plans", lambda *a, **k: PLANS)  # the CKA is the smoke suite's business
    suite = replace(SUITES["smoke"], main_methods=("zero-shot", "decoder-only"), lr_grid=(1e-4, 1e-3))
    out = tmp_path / "out"
    choice = select_learning_rates(suite, out=out, data_root=None, threads=1)
    assert {m: c["lr"] for m, c in choice.items()} == {"decoder-only": 1e-3, "repsam": 1e-4}
    assert len(calls) == 4 and {c.val_split for c in calls} == {"val"} and {c.lr for c in calls} == {1e-4, 1e-3}
    rec = json.loads((out / "lr.json").read_text())
    assert rec["split"] == "val" and rec["methods"]["repsam"]["grid"] == {"0.0001": 0.5, "0.001": pytest.approx(0.4991)}
    assert len(list((out / "lr").glob("*.json"))) == 4 and not (tmp_path / "runs" / calls[0].run_name).exists()
    calls.clear()
    assert select_learning_rates(suite, out=out, data_root=None, threads=1) == choice and calls == []  # resumed
    assert select_learning_rates(replace(suite, lr_grid=()), out=out, data_root=None) == {}


def test_every_rows_decoder_trains_at_the_controls_lr():
    suite = SUITES["study"]
    rows = {v.label: v for v in variants(main_methods=suite.main_methods, design="study")}
    lrs = {"decoder-only": {"lr": 3e-4}, "vera": {"lr": 1e-2}}
    vera, _ = cell_config(suite, rows["vera"], "tabletop", "/d", 42, PLANS, "/w", lrs=lrs)
    control, _ = cell_config(suite, rows["decoder-only"], "tabletop", "/d", 42, PLANS, "/w", lrs=lrs)
    assert (vera.lr, vera.decoder_lr) == (1e-2, 3e-4) and (control.lr, control.decoder_lr) == (3e-4, None)
    assert cell_config(suite, rows["vera"], "tabletop", "/d", 42, PLANS, "/w", lrs={})[0].decoder_lr is None

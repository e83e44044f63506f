"""Study round two (issue 34): its rows, per-domain seeds, seed-major order, the budget each matched row follows,
and the lr stage over two seeds that extends a grid whose edge wins."""

from __future__ import annotations

import json
from dataclasses import asdict, replace
from types import SimpleNamespace

import pytest

from backend.errors import ConfigError
from backend.study.suite import SUITES, SuiteConfig, cell_adapter, variants
from backend.study.stages import select_learning_rates
from backend.study.suite import domain_seeds, suite_cells

SHAPES = [[(128, 384), (128, 128)]] * 12  # sam-tiny's attn.qkv / attn.proj
PAPER = {b: (8 if b < 3 else 4) for b in range(12)}
PLANS = {"shapes": SHAPES, "budget": 73728, "budgets": {"paper": 46080, "calibrated": 39936},
         "plans": {"paper": PAPER, "calibrated": {b: (8 if b == 0 else 4) for b in range(12)},
                   "regimes": {b: 8 for b in range(12)}, "inverted:paper": {b: PAPER[11 - b] for b in range(12)},
                   "proportional": {b: 8 for b in range(12)}}}


def test_study2_rows_seeds_and_order():
    s = SUITES["study2"]
    assert SuiteConfig(**json.loads(json.dumps(asdict(s)))) == s  # suite.json gives it back
    rows = {v.label: v for v in variants(design="study2")}
    main = [k for k, v in rows.items() if "main" in v.tables]
    assert len(main) == 11 and all(not rows[k].depth and rows[k].edge_weight == 0 for k in main)
    assert {rows[k].strategy for k in main if rows[k].method == "repsam"} == {
        "paper", "calibrated", "inverted:paper", "random:paper:1", "random:paper:2", "random:paper:3", "proportional"}
    assert rows["LoRA at paper-rule budget"].budget_of == "paper"
    assert rows["LoRA at calibrated-rule budget"].budget_of == "calibrated"
    abl = [v for v in rows.values() if v.tables == ("ablation",)]
    assert sorted(v.edge_weight for v in abl) == [0.0, 0.25, 0.5, 1.0] and all(v.depth for v in abl)
    assert len(domain_seeds(s, "transparent")) == len(domain_seeds(s, "textureless")) == 10
    assert domain_seeds(s, "tabletop") == (42, 123, 456, 789, 1024) == domain_seeds(s, "transparent", abl[0])
    cells = suite_cells(s)
    assert len(cells) == 11 * 25 + 4 * 5
    order = [s.seeds.index(c[2]) for c in cells]
    assert order == sorted(order)  # seed by seed: an interrupted run holds complete pairs
    assert [c[1] for c in cells[:33]] == ["textureless"] * 11 + ["tabletop"] * 11 + ["transparent"] * 11


@pytest.mark.parametrize("bad, match", [
    (dict(domain_seeds={"bin": (42,)}), "domain_seeds"),
    (dict(domain_seeds={"tabletop": (7,)}), "domain_seeds"),
    (dict(lr_seeds=(7,)), "lr_seeds"),
    (dict(cka_seeds=-1), "cka_seeds"),
])
def test_study2_validation(bad, match):
    with pytest.raises(ConfigError, match=match):
        replace(SUITES["study2"], **bad)


def test_budget_matched_rows_follow_their_rule():
    s = SUITES["study2"]
    rows = {v.label: v for v in variants(design="study2")}
    from backend.models.adapters import encoder_params

    for label, rule in (("LoRA at paper-rule budget", "paper"), ("LoRA at calibrated-rule budget", "calibrated")):
        ad = cell_adapter(s, rows[label], PLANS)
        assert ad.method == "lora"
        got = encoder_params(ad, SHAPES)
        assert abs(got - PLANS["budgets"][rule]) <= 3072, (label, got)  # the nearest uniform rank: r . 3072 each
    assert cell_adapter(s, rows["RepSAM (paper rule)"], PLANS).ranks == PAPER
    assert cell_adapter(s, rows["paper ranks inverted"], PLANS).ranks == PLANS["plans"]["inverted:paper"]


def test_lr_stage_two_seeds_extends_a_winning_edge(tmp_path, monkeypatch):
    import backend.study.plans as plans_mod
    import backend.training.trainer as trainer

    calls = []

    def fake_finetune(cfg, **_):  # the control peaks inside the grid; repsam keeps rising past the top edge
        calls.append(cfg)
        m = 0.5 - abs(cfg.lr - 3e-4) if cfg.adapter.method == "decoder-only" else 0.3 + cfg.lr
        m += 0.001 * (cfg.seed == 123)
        (tmp_path / "runs" / cfg.run_name).mkdir(parents=True)
        return SimpleNamespace(metrics={"eval": {"overall": {"point": {"miou": m}, "box": {"miou": m}}}},
                               run_dir=tmp_path / "runs" / cfg.run_name, completed=True)

    monkeypatch.setattr(trainer, "finetune", fake_finetune)
    monkeypatch.setattr(plans_mod, "domain_plans", lambda *a, **k: PLANS)
    suite = replace(SUITES["smoke"], main_methods=("zero-shot", "decoder-only"), lr_grid=(1e-4, 3e-4, 1e-3),
                    seeds=(42, 123), lr_seeds=(42, 123), lr_extend=True)
    out = tmp_path / "out"
    choice = select_learning_rates(suite, out=out, data_root=None, threads=1)
    assert choice["decoder-only"]["lr"] == 3e-4 and choice["decoder-only"]["extended"] == []
    rep = choice["repsam"]
    assert rep["extended"] == [pytest.approx(3.33e-3)] and rep["lr"] == pytest.approx(3.33e-3) and rep["edge_wins"]
    assert set(rep["curve"]) == {"0.0001", "0.0003", "0.001", "0.00333"} and set(rep["curve"]["0.001"]) == {"42", "123"}
    assert {c.seed for c in calls} == {42, 123} and len(calls) == 2 * 3 + 2 * 4  # 3 control rates, 3 + 1 for repsam
    assert {c.val_split for c in calls} == {"val"}
    rec = json.loads((out / "lr.json").read_text())
    assert rec["seeds"] == [42, 123] and "one step past it" in rec["rule"]
    calls.clear()
    assert select_learning_rates(suite, out=out, data_root=None, threads=1) == choice and calls == []  # resumed


def test_independent_cka_seeds_draw_disjoint_images_and_plan_both_rules(tmp_path):
    """The CKA of a suite with cka_seeds: each seed its own train frames and natural halves (the report says
    independent_seeds), the paper and calibrated plans with their budgets; too few train frames is refused."""
    from backend.errors import DatasetError
    from backend.study.plans import domain_plans

    suite = replace(SUITES["smoke"], cka_images=2, cka_seeds=3)
    res = domain_plans(suite, "toy", "toy", tmp_path, {"paper", "calibrated", "random:paper:1"})
    assert res["report"]["config"]["independent_seeds"] is True and len(res["report"]["seeds"]) == 3
    assert set(res["plans"]) >= {"paper", "calibrated", "random:paper:1", "regimes"}
    assert set(res["budgets"]) == {"paper", "calibrated"} and all(v > 0 for v in res["budgets"].values())
    with pytest.raises(DatasetError, match="train frames"):
        domain_plans(replace(suite, cka_images=6), "toy", "toy", tmp_path / "b", {"paper"})  # 18 > 16 toy frames


def test_target_floor_from_scene_disjoint_halves(tmp_path):
    """Two halves of one domain never share a scene; the floor is per block, cached per base weights."""
    import numpy as np

    from backend.analysis.images import draw_group_halves, scene_of
    from backend.study.plans import domain_target_floor

    groups = ["a", "a", "b", "b", "c", "c", "d", "d", "e", "e"]
    for seed in (1, 2, 3):
        ia, ib = draw_group_halves(groups, 3, seed)
        assert not {groups[i] for i in ia} & {groups[i] for i in ib} and len(ia) == len(ib) >= 2
    assert scene_of(SimpleNamespace(meta={"scene_id": 3})) == "3" and \
        scene_of(SimpleNamespace(meta={"frame_id": "test/000001/000004"})) == "test/000001"
    with pytest.raises(Exception, match="2 scenes"):
        draw_group_halves(["a"] * 6, 2, 0)
    suite = replace(SUITES["smoke"], cka_images=3, cka_seeds=2)
    res = domain_target_floor(suite, "toy", "toy", tmp_path)
    assert len(res["rho"]) == 12 and all(0 < v <= 1 for v in res["rho"].values()) and res["n_images"] == 3
    assert np.asarray(res["per_seed"]).shape == (2, 12)
    assert domain_target_floor(suite, "toy", "toy", tmp_path) == json.loads(
        (tmp_path / "cka" / "toy__target_floor.json").read_text())  # cached

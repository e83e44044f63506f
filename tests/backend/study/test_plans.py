"""The rules the study's stages share (backend.study.plans, the lr stage's trials): which plans a domain holds, the
budget that bounds them, and the trial names that the committed lr stages of both studies were written under."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from backend.errors import DatasetError
from backend.study.plans import cached_plans, plan_strategies, plans_path, uniform_budget
from backend.study.stages import LrTrial, lr_domains, lr_representatives, lr_trials
from backend.study.suite import SUITES, current_record, domain_data, rank_strategies, suite_rows

ROOT = Path(__file__).resolve().parents[3]
SHAPES = [[(128, 384), (128, 128)]] * 12  # sam-tiny's attn.qkv / attn.proj


def test_each_design_asks_for_the_plans_of_its_repsam_rows_and_what_they_permute():
    assert rank_strategies(suite_rows(SUITES["study"])) == {"regimes", "inverted", "random", "proportional"}
    study2 = rank_strategies(suite_rows(SUITES["study2"]))
    assert study2 == {"paper", "calibrated", "inverted:paper", "proportional"} | {f"random:paper:{k}" for k in (1, 2, 3)}
    assert plan_strategies(study2) == study2 | {"regimes"}  # "paper" is there already: the permuted rule
    assert plan_strategies({"inverted:calibrated"}) == {"inverted:calibrated", "calibrated", "regimes"}
    assert rank_strategies(suite_rows(SUITES["smoke"])) == {"regimes"}  # classic: RepSAM and RepSAM-RGB
    lora_only = [v for v in suite_rows(SUITES["smoke"]) if v.method != "repsam"]
    assert rank_strategies(lora_only) == set() and plan_strategies(set()) == {"regimes"}  # budget rows read regimes


def test_the_budget_is_uniform_lora_at_the_budget_rank():
    assert uniform_budget(SHAPES, 8) == 8 * 12 * (128 + 384 + 128 + 128) == 73728
    assert uniform_budget(SHAPES[:1], 1) == 768


def test_a_record_of_other_weights_or_without_its_report_is_not_cached(tmp_path):
    path = plans_path(tmp_path, "toy")
    assert path == tmp_path / "cka" / "toy.json" and cached_plans(tmp_path, "toy", "b") is None
    path.parent.mkdir()
    path.write_text(json.dumps({"base": "b", "plans": {}}))
    assert current_record(path, "b") is not None and cached_plans(tmp_path, "toy", "b") is None  # no report
    path.write_text(json.dumps({"base": "b", "plans": {}, "report": {}}))
    assert cached_plans(tmp_path, "toy", "b") is not None and cached_plans(tmp_path, "toy", "other") is None


def test_a_domain_needs_its_folder(tmp_path):
    assert domain_data("toy", None) == "toy"
    with pytest.raises(DatasetError, match="needs --data-root"):
        domain_data("tabletop", None)
    with pytest.raises(DatasetError, match="does not exist"):
        domain_data("tabletop", tmp_path)
    (tmp_path / "tabletop").mkdir()
    assert domain_data("tabletop", tmp_path) == str(tmp_path / "tabletop")


@pytest.mark.parametrize("name", ["study", "study2"])
def test_the_committed_lr_stages_are_named_by_the_trials(name):
    """Every lr record of a committed study is one of its suite's trials by name (a running study keeps writing under
    these names), and the finished round-one stage is all of them."""
    suite = SUITES[name]
    names = {t.name for m in lr_representatives(suite) for t in lr_trials(suite, m)}
    stage = ROOT / "bench/results/experiments" / name / "lr.json"
    chosen = json.loads(stage.read_text())["methods"] if stage.exists() else {}
    for m, rec in chosen.items():  # the steps past a winning edge that the stage recorded (lr_extend)
        names |= {t.name for t in lr_trials(suite, m, tuple(rec.get("extended") or ()))}
    committed = {p.stem for p in (ROOT / "bench/results/experiments" / name / "lr").glob("*.json")}
    assert committed and committed <= names
    if name == "study":
        assert committed == names and all("__s" not in n for n in names)  # one seed: no seed in the name
    else:
        per_method = len(suite.lr_grid) * len(lr_domains(suite)) * len(suite.lr_seeds)
        assert len(lr_trials(suite, "lora")) == per_method == 18


def test_the_controls_trials_train_their_decoder_at_their_own_rate():
    suite = SUITES["study2"]
    assert {t.control_lr for t in lr_trials(suite, "decoder-only", control_lr=3e-4)} == {None}
    trials = lr_trials(suite, "lora", (1e-4,), control_lr=3e-4)
    assert {t.control_lr for t in trials} == {3e-4} and {t.lr for t in trials} == {1e-4}
    assert LrTrial("lora", "tabletop", 1e-4, 3e-4, 42).name == "lora__tabletop__lr0.0001__s42"

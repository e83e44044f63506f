"""The outline outcomes' paired tests: Wilcoxon on grasp offset and finger contacts, McNemar on collisions, one Holm
family over every scenario and comparison (pure statistics over trial records)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import wilcoxon
from statsmodels.stats.multitest import multipletests

from backend.grasping.family import family_markdown, holm_family
from backend.grasping.outline import outline_tests


def _rec(model, seed, trial, *, offset, finger, collision, scenario="standard", failure=""):
    return {"model": model, "scenario": scenario, "seed": seed, "trial": trial, "success": True,
            "collision": collision, "failure": failure, "grasp_offset_m": offset, "finger_on_target": finger}


def _report(scenario, rng, *, lora_gain):
    """zs, lora and repsam on 3 seeds x 12 trials; lora's grasp lies `lora_gain` m nearer the centroid."""
    recs = []
    for s in range(3):
        for t in range(12):
            base = 0.03 + 0.01 * rng.random()
            recs.append(_rec("zs", s, t, offset=base, finger=0.5, collision=t < 6, scenario=scenario))
            recs.append(_rec("lora", s, t, offset=base - lora_gain + 0.001 * rng.standard_normal(), finger=0.5,
                             collision=t < 2, scenario=scenario))
            recs.append(_rec("repsam", s, t, offset=base + 0.001 * rng.standard_normal(), finger=0.5,
                             collision=t < 6, scenario=scenario))
    # a scene without a target (never a pair) and a trial with no grasp planned (no offset: left out of that test)
    recs += [_rec(m, 0, 12, offset=0.5, finger=0.0, collision=True, scenario=scenario, failure="no_target")
             for m in ("zs", "lora", "repsam")]
    recs[0]["grasp_offset_m"] = recs[0]["finger_on_target"] = None
    return {"scenario": scenario, "models": ["oracle", "zs", "lora", "repsam"], "baseline": "zs", "records": recs}


def test_outline_family_finds_a_real_offset_gain_and_fewer_collisions_and_nothing_else():
    rng = np.random.default_rng(0)
    reports = {"standard": _report("standard", rng, lora_gain=0.01), "bin": _report("bin", rng, lora_gain=0.0)}
    out = outline_tests(reports)
    # per scenario: lora vs zs, repsam vs zs, repsam vs lora; three outcomes each
    assert len(out["tests"]) == 2 * 3 * 3 and "18 paired tests" in out["note"]
    by = {(t["scenario"], t["model"], t["vs"], t["outcome"]): t for t in out["tests"]}
    off = by[("standard", "lora", "zs", "grasp_offset_m")]
    recs = reports["standard"]["records"]
    a = np.array([r["grasp_offset_m"] for r in recs if r["model"] == "lora" and r["failure"] != "no_target"][1:], float)
    b = np.array([r["grasp_offset_m"] for r in recs if r["model"] == "zs" and r["failure"] != "no_target"][1:], float)
    assert off["n_pairs"] == 35  # 36 trials, one with no offset for zs; the no-target scene is never a pair
    assert off["mean_diff"] == pytest.approx(100 * np.mean(a - b)) and off["mean_diff"] == pytest.approx(-1.0, abs=0.1)
    assert off["p"] == pytest.approx(wilcoxon(a - b).pvalue) and off["better"] is True and off["significant"]
    col = by[("standard", "lora", "zs", "collision")]
    assert (col["n_pairs"], col["only_model"], col["only_other"]) == (36, 0, 12) and col["better"] is True
    assert col["significant"]
    # equal outcomes: p 1, no direction; bin's lora has no offset gain
    fin = by[("standard", "lora", "zs", "finger_on_target")]
    assert fin["p"] == 1.0 and fin["better"] is None and not fin["significant"]
    assert not by[("bin", "lora", "zs", "grasp_offset_m")]["significant"]
    assert by[("standard", "repsam", "lora", "grasp_offset_m")]["better"] is False  # repsam is the farther one
    raw = [t["p"] for t in out["tests"]]
    assert [t["p_holm"] for t in out["tests"]] == pytest.approx(list(multipletests(raw, method="holm")[1]))


def test_reports_without_the_outline_outcomes_are_skipped_and_the_family_carries_the_outline():
    rng = np.random.default_rng(1)
    old = _report("clutter", rng, lora_gain=0.01)
    for r in old["records"]:
        r.pop("grasp_offset_m"), r.pop("finger_on_target")
    out = outline_tests({"clutter": old})
    assert {t["outcome"] for t in out["tests"]} == {"collision"}  # made before the offset and finger outcomes
    fam = holm_family({"standard": {**_report("standard", rng, lora_gain=0.01), "aggregates": []}})
    assert len(fam["outline"]["tests"]) == 9
    md = family_markdown(fam)
    assert "Outline outcomes (Holm over all 9 paired tests" in md and "| standard | lora | zs | grasp_offset_m |" in md
    assert outline_tests({})["tests"] == []

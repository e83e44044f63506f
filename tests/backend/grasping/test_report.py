"""Aggregation: per-seed rates, mean +- std over seeds, paired t-test vs the baseline with Holm correction."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats
from statsmodels.stats.multitest import multipletests

from backend.grasping.report import aggregate, write_report


def _rec(model, seed, trial, success, *, iou=0.8, regrasps=0):
    return {"model": model, "scenario": "standard", "seed": seed, "trial": trial, "success": success,
            "collision": False, "slip": not success, "regrasps": regrasps, "failure": "" if success else "dropped",
            "iou": iou, "planning_s": 0.1, "execution_s": 1.0, "render_s": 0.2, "segmentation_s": 0.3, "steps": 10,
            "target": {}, "attempts": []}


def _records(rates: dict[str, list[float]], trials=10):
    recs = []
    for m, per_seed in rates.items():
        for s, r in zip((1, 2, 3, 4), per_seed):
            for t in range(trials):
                recs.append(_rec(m, s, t, t < round(r * trials), iou=None if m == "empty" else 0.8))
    return recs


def test_rates_tests_and_holm():
    rates = {"oracle": [1.0, 0.9, 1.0, 0.9], "box-only": [0.2, 0.3, 0.1, 0.2], "zs": [0.5, 0.4, 0.6, 0.5],
             "lora": [0.7, 0.6, 0.8, 0.6], "repsam": [0.8, 0.9, 0.8, 0.7]}
    rep = aggregate(_records(rates), scenario="standard", models=list(rates), seeds=[1, 2, 3, 4], trials=10)
    assert rep.baseline == "zs" and rep.complete
    for m, r in rates.items():
        row = rep.row(m)
        assert row.per_seed["success"] == pytest.approx(r)
        assert row.mean["success"] == pytest.approx(np.mean(r))
        assert row.std["success"] == pytest.approx(np.std(r, ddof=1))
        assert row.mean["time_s"] == pytest.approx(1.6)
    assert rep.row("oracle").test is None and rep.row("zs").test is None
    p = [stats.ttest_rel(rates[m], rates["zs"]).pvalue for m in ("lora", "repsam")]
    adj = multipletests(p, method="holm")[1]
    assert rep.row("lora").test["p"] == pytest.approx(p[0])
    assert rep.row("lora").test["p_holm"] == pytest.approx(adj[0])
    assert rep.row("repsam").test["p_holm"] == pytest.approx(adj[1])
    assert rep.row("repsam").test["diff"] == pytest.approx(np.mean(rates["repsam"]) - np.mean(rates["zs"]))
    md = rep.markdown()
    assert "| repsam |" in md and "oracle (reference)" in md and "zs (baseline)" in md
    assert "+30.0" in md  # repsam: 80 % vs 50 %


def test_missing_trials_mark_the_report_incomplete_and_json_has_no_nan(tmp_path):
    recs = [r for r in _records({"oracle": [1, 1], "empty": [0, 0]}, trials=3) if not (r["seed"] == 2 and r["trial"] == 2)]
    rep = aggregate(recs, scenario="standard", models=["oracle", "empty"], seeds=[1, 2], trials=3)
    assert not rep.complete
    assert rep.row("oracle").n_trials == 5
    j, m = write_report(rep, tmp_path)
    data = json.loads(j.read_text())  # strict JSON: NaN IoU of "empty" became null
    assert data["aggregates"][1]["mean"]["iou"] is None
    assert len(data["records"]) == 10
    assert "INCOMPLETE" in m.read_text()


def test_scenes_without_a_graspable_target_are_left_out_of_every_rate():
    recs = _records({"oracle": [1.0, 0.5], "zs": [0.5, 0.5]}, trials=4)
    for r in recs:  # trial 3 of seed 1 had no graspable target: the same for every row, no model ran
        if r["seed"] == 1 and r["trial"] == 3:
            r.update(success=False, failure="no_target", iou=None, slip=False)
    rep = aggregate(recs, scenario="standard", models=["oracle", "zs"], seeds=[1, 2], trials=4)
    assert rep.complete and rep.row("oracle").n_trials == 8 and rep.row("oracle").n_no_target == 1
    assert rep.row("oracle").per_seed["success"] == pytest.approx([1.0, 0.5])  # 3 of 3 scored, not 3 of 4
    assert rep.row("zs").per_seed["success"] == pytest.approx([2 / 3, 0.5])
    assert "1 scenes without a graspable target" in rep.markdown()


def test_mcnemar_counts_discordant_trials_and_the_family_spans_scenarios(tmp_path):
    from statsmodels.stats.contingency_tables import mcnemar

    from backend.grasping.family import holm_family, write_family
    from backend.grasping.report import mcnemar_exact

    rates = {"zs": [0.3, 0.4, 0.3, 0.4], "lora": [0.6, 0.7, 0.6, 0.6], "repsam": [0.6, 0.8, 0.7, 0.7]}
    recs = _records(rates)
    recs.append({**_rec("zs", 1, 10, False), "failure": "no_target"})  # no target: never a pair
    recs.append({**_rec("lora", 1, 10, False), "failure": "no_target"})
    m = mcnemar_exact(recs, "lora", "zs", scenario="standard")
    # trial t succeeds when t < rate * 10, so lora succeeds on every trial zs does: only b is discordant
    assert m["n_pairs"] == 40 and m["only_other"] == 0 and m["only_model"] == 11 and m["both"] == 14
    assert m["p"] == pytest.approx(mcnemar([[14, 11], [0, 15]], exact=True).pvalue)
    rep = aggregate(recs, scenario="standard", models=list(rates), seeds=[1, 2, 3, 4], trials=10)
    assert rep.row("lora").mcnemar["only_model"] == 11 and "lora" in rep.row("repsam").vs
    assert "McNemar" in rep.markdown() and "Direct: repsam vs lora" in rep.markdown()
    for sc in ("standard", "clutter"):
        write_report(aggregate([{**r, "scenario": sc} for r in recs], scenario=sc, models=list(rates),
                               seeds=[1, 2, 3, 4], trials=10), tmp_path / sc)
    path = write_family(tmp_path)
    fam = json.loads(path.read_text())
    assert len(fam["ttest"]) == 4 and len(fam["mcnemar"]) == 6  # 2 models x 2 scenarios; + repsam vs lora x 2
    raw = [f["p"] for f in fam["ttest"]]
    assert [f["p_holm"] for f in fam["ttest"]] == pytest.approx(list(multipletests(raw, method="holm")[1]))
    assert json.loads((tmp_path / "clutter" / "grasping.json").read_text())["family"] == fam
    success_tests = (tmp_path / "family.md").read_text().split("Outline outcomes")[0]
    assert success_tests.count("| clutter |") == 5
    assert holm_family({})["ttest"] == []

"""docs/results.md and README's results block are what scripts/readme_tables.py writes from the result JSON, and
its weights stamps mark tables of other weights STALE (pure file reading: no model, no torch)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.fixtures.scripts import load_script

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tables():
    return load_script("readme_tables")


def fake_shipped(tables, identity="sam-tiny@sha256:00000000000000aa", step=100, metrics=None):
    s = tables.Shipped.__new__(tables.Shipped)
    s.identity, s.step, s.metrics, s.input_px, s.card = identity, step, metrics or {"point_miou": 0.5}, 384, {}
    return s


def test_results_doc_is_current(tables, capsys):
    """Fails when a result JSON changed and `python scripts/readme_tables.py` was not rerun."""
    assert tables.main(["--check"]) == 0, capsys.readouterr().err


def test_shipped_identity_is_base_identity_format(tables):
    ident = tables.Shipped().identity
    assert ident.startswith("sam-tiny@sha256:") and len(ident.split(":")[1]) == 16


def test_stamp_marks_other_weights_stale(tables):
    shipped = fake_shipped(tables)
    same = tables.stamp(shipped, {shipped.identity})
    assert not any("STALE" in line for line in same) and shipped.identity in same[0]
    other = tables.stamp(shipped, {"sam-tiny@sha256:00000000000000bb"})
    assert other[0] == ("**STALE: made on `sam-tiny@sha256:00000000000000bb`, shipped weights are "
                        "`sam-tiny@sha256:00000000000000aa`.**")
    assert tables.stamp(shipped, None) == ["Weights: weights not recorded."]


def test_grasping_model_ids_give_the_base(tables):
    assert tables.base_ids("dir:sha256:fe2e84b1b7e69ef4+sam-tiny@sha256:c7b404e926d4eb2a") == \
        {"sam-tiny@sha256:c7b404e926d4eb2a"}
    assert tables.base_ids("oracle") == set()


def test_unrecorded_weights_are_stale_only_when_the_step_differs(tables):
    shipped = fake_shipped(tables)
    same = tables._sam_tiny_stamp(shipped, {"weights": "shipped", "weights_step": 100,
                                            "weights_card_metrics": {"point_miou": 0.5}})
    assert "weights not recorded" in same[-1] and not any("STALE" in line for line in same)
    old = tables._sam_tiny_stamp(shipped, {"weights": "shipped", "weights_step": 90, "weights_card_metrics": {}})
    assert old[0].startswith("**STALE: made on sam-tiny pretraining step 90")


def _layer(i, value, floor, shifted):
    return {"layer": i, "value": value, "std": 0.01, "n_images": 48, "n_tokens": 100, "definition": "domain CKA",
            "floor": floor, "floor_std": 0.005, "shift": floor - value, "shift_p_holm": 0.01 if shifted else 0.5,
            "shifted": shifted}


def _report(target, values, floors, shifted, version=2):
    return {"version": version, "model": "sam-tiny", "source": "datasets/synth/natural", "target": target,
            "measure": "domain", "definition": "domain CKA", "n_images": 48, "seeds": [42, 123],
            "layers": [_layer(i, v, f, s) for i, (v, f, s) in enumerate(zip(values, floors, shifted))],
            "tokens": "valid", "floor_test": "one-sided paired t-test, Holm", "warnings": ["sizes differ"]}


def test_cka_version_2_table_and_verdicts(tables, tmp_path):
    (tmp_path / "a.json").write_text(json.dumps(_report("datasets/synth/bin", [0.6, 0.97], [0.95, 0.98],
                                                        [True, False])))
    (tmp_path / "b.json").write_text(json.dumps(_report("datasets/synth/clutter", [0.96, 0.97], [0.95, 0.98],
                                                        [False, False])))
    old = _report("datasets/synth/sequence", [0.9, 0.9], [0.9, 0.9], [False, False], version=1)
    (tmp_path / "c.json").write_text(json.dumps(old))
    text = "\n".join(tables.cka(fake_shipped(tables), folder=tmp_path))
    assert "| block | bin | clutter |" in text
    assert "| 0 | 0.600 ± 0.010 / 0.950 * | 0.960 ± 0.010 / 0.950 |" in text
    assert "**bin**: block 0 shifted beyond the floor" in text
    assert "**clutter**: no measurable shift above the floor" in text
    assert "warning: sizes differ" in text
    assert "(sequence): (report format 1: regenerate with scripts/refresh_shipped.sh)" in text
    assert "Weights: weights not recorded" in text


def _trials(scenario, model, seeds, trials, p_success, rng):
    return [{"scenario": scenario, "model": model, "seed": s, "trial": t, "model_id": "sam-tiny@sha256:00000000000000aa",
             "success": bool(rng.random() < p_success), "failure": None, "iou": 0.5, "collision": False,
             "slip": False, "regrasps": 0, "planning_s": 1.0, "execution_s": 1.0, "render_s": 0.5,
             "segmentation_s": 0.5, "grasp_offset_m": 0.01,
             "finger_on_target": 1.0} for s in seeds for t in range(trials)]


def test_grasping_section_reports_only_what_survives_one_holm_family(tables, tmp_path):
    """The README grasping table takes its p values from the one family over all scenarios (McNemar beside the
    t-test) and names exactly the comparisons that survive; reports without a family say they predate it."""
    import numpy as np

    from backend.grasping.family import write_family
    from backend.grasping.report import aggregate, write_report

    rng = np.random.default_rng(0)
    seeds, trials = [42, 123, 456], 30
    models = ["oracle", "sam-tiny", "backend/models/weights/adapters/lora", "backend/models/weights/adapters/repsam"]
    # RepSAM far better than zero-shot in standard only; LoRA far worse in bin only; everything else equal
    for sc, p_lora, p_repsam in (("standard", 0.3, 0.95), ("bin", 0.02, 0.3)):
        recs = (_trials(sc, "oracle", seeds, trials, 1.0, rng) + _trials(sc, "sam-tiny", seeds, trials, 0.3, rng)
                + _trials(sc, models[2], seeds, trials, p_lora, rng) + _trials(sc, models[3], seeds, trials, p_repsam, rng))
        if sc == "standard":  # RepSAM grasps 0.5 cm nearer the centroid than every other model on every trial
            for r in recs:
                r["grasp_offset_m"] = 0.005 if r["model"] == models[3] else 0.01
        write_report(aggregate(recs, scenario=sc, models=models, seeds=seeds, trials=trials), tmp_path / sc)
    before = "\n".join(tables.grasping(fake_shipped(tables), folder=tmp_path))
    assert "predate the one-family correction" in before
    block = tables.grasping_block(fake_shipped(tables), folder=tmp_path)  # README claims nothing from such reports
    assert "no result is claimed here" in block and "| model |" not in block
    write_family(tmp_path)
    block = tables.grasping_block(fake_shipped(tables), folder=tmp_path)
    assert block.startswith(tables.GRASP_BEGIN) and "| model |" not in block  # the tables stay in results.md
    assert "Outcomes that depend" not in block and "docs/results.md#grasping" in block
    # README's headline names per model where its McNemar survives, in the table's scenario order, and no more
    assert "+ RepSAM (shipped) grasps more targets in standard (1 of 2)" in block
    assert "+ LoRA (shipped) grasps fewer targets in bin (1 of 2)" in block
    assert "+ RepSAM (shipped) vs + LoRA (shipped): differ in standard" in block
    assert "seed-level t-test" in block and "p 0" not in block  # the p values stay in results.md
    fewer = "- + LoRA (shipped): grasps fewer targets than sam-tiny zero-shot on the paired trials in bin ("
    text = "\n".join(tables.grasping(fake_shipped(tables), folder=tmp_path))
    assert "| model | standard | bin |" in text
    repsam_row = next(x for x in text.splitlines() if x.startswith("| + RepSAM (shipped) |"))
    assert repsam_row.split("|")[2].strip().endswith("*") and not repsam_row.split("|")[3].strip().endswith("*")
    assert "one family over every comparison" in text and "McNemar" in text
    # results.md reads the family the same way as README, under the full table
    reading = text.split("What survives one Holm family")[1].split("Outcomes that depend on the mask's outline")[0]
    assert "- + RepSAM (shipped): grasps more targets than sam-tiny zero-shot on the paired trials in standard (" \
        in reading and fewer in reading and "directly: differ in standard" in reading
    # collision 0 %, grasp offset 0.01 m = 1.0 cm (the report aggregates it in cm), every finger contact on target
    outline = text.split("Outcomes that depend on the mask's outline")[1]
    assert "| oracle (GT mask) | 0 / 1.0 / 100 | 0 / 1.0 / 100 |" in outline
    assert "| + RepSAM (shipped) | 0 / 0.5 / 100 | 0 / 1.0 / 100 |" in outline
    # the outline family (Wilcoxon on the paired trials): RepSAM's offset gain survives, equal outcomes do not
    assert "| standard | + RepSAM (shipped) vs sam-tiny zero-shot | -0.5 cm, p " in outline
    assert "| bin | + RepSAM (shipped) vs sam-tiny zero-shot | +0.0 cm, p 1 | +0.0 pp, p 1 | 0 / 0, p 1 |" in outline
    n_outline = int(block.split("Outline outcomes (their own family): ")[1].split(" of ")[0])
    surv = text.split("Outline outcomes, as their own Holm family (")[1]
    assert n_outline == surv.split("## ")[0].count(" (p ")
    assert "- + RepSAM (shipped) vs sam-tiny zero-shot: grasp offset -0.5 cm in standard (p " in surv
    assert "better" in surv
    assert "- + RepSAM (shipped) vs + LoRA (shipped): grasp offset -0.5 cm in standard (p " in surv
    bullets = [x for x in surv.split(tables.GRASP_END)[0].splitlines() if x.startswith("- ")]
    assert "- Nothing survives in bin." in bullets and not any("finger" in x or "collisions" in x for x in bullets)
    # a scenario whose report predates the outline outcomes (not rerun yet) shows "–" there, and nothing breaks
    bin_json = tmp_path / "bin" / "grasping.json"
    old = json.loads(bin_json.read_text())
    for a in old["aggregates"]:
        a["mean"].pop("grasp_offset_m", None)
    bin_json.write_text(json.dumps(old))
    text = "\n".join(tables.grasping(fake_shipped(tables), folder=tmp_path))
    assert "| – |" in text.split("Outcomes that depend on the mask's outline")[1]


def test_pilot_section_shows_the_curves_and_what_the_rule_chose(tables, tmp_path):
    from backend.study.pilot import PilotConfig, choose_budget

    cfg = PilotConfig(steps=(25, 50))
    curves = {"textureless": {"decoder-only": {42: {25: 0.40, 50: 0.45}, 123: {25: 0.41, 50: 0.44}},
                              "lora": {42: {25: 0.40, 50: 0.60}, 123: {25: 0.42, 50: 0.61}}}}
    import dataclasses

    doc = {"base": "sam-tiny@sha256:00000000000000aa@256px", "config": dataclasses.asdict(cfg),
           "curves": json.loads(json.dumps(curves)), "choice": choose_budget(curves, control="decoder-only",
                                                                              adapter="lora")}
    (tmp_path / "pilot.json").write_text(json.dumps(doc))
    text = "\n".join(tables.pilot(fake_shipped(tables), path=tmp_path / "pilot.json"))
    assert "| textureless | lora | 123 | 0.420 | 0.610 |" in text and "a 256 px input" in text
    assert "**No budget chosen yet** (4 of 8 curves done)" in text  # two domains x two methods x two seeds wanted
    doc["config"]["domains"] = ["textureless"]
    (tmp_path / "pilot.json").write_text(json.dumps(doc))
    assert "**Chosen budget: 50 steps.**" in "\n".join(tables.pilot(fake_shipped(tables), path=tmp_path / "pilot.json"))


def test_a_pilot_stopped_on_purpose_says_why_and_every_pilot_is_listed(tables, tmp_path, monkeypatch):
    from backend.study.pilot import PilotConfig
    import dataclasses

    study = tmp_path / "experiments" / "study"
    for name, n in (("pilot", 2), ("pilot2", 1)):
        (study / name).mkdir(parents=True)
        doc = {"base": "sam-tiny@sha256:00000000000000aa@256px", "config": dataclasses.asdict(PilotConfig(steps=(25,))),
               "curves": {"textureless": {"decoder-only": {str(s): {"25": 0.4} for s in (42, 123)[:n]}}},
               "choice": {"step": None, "per_step": {}}}
        (study / name / "pilot.json").write_text(json.dumps(doc))
    (study / "pilot2" / "SUPERSEDED.md").write_text("the decoder was unstable\n")
    monkeypatch.setattr(tables, "RESULTS", tmp_path)
    text = "\n".join(tables.pilots(fake_shipped(tables)))
    assert text.index("#### `pilot`") < text.index("#### `pilot2`")
    assert "**Stopped after 1 of 8 curves, superseded**: the decoder was unstable" in text
    assert "**No budget chosen yet** (2 of 8 curves done)" in text  # the other, without a note, is still running


def test_a_running_study_shows_its_progress_rates_control_family_and_moved_blocks(tables, tmp_path, monkeypatch):
    base = "sam-tiny@sha256:00000000000000aa@256px"
    study = tmp_path / "experiments" / "study"
    (study / "cells").mkdir(parents=True)
    (study / "suite.json").write_text(json.dumps({"suite": {"name": "study", "design": "study", "steps": 50,
                                                            "steps_source": "--steps 50 given", "seeds": [42],
                                                            "image_size": 256, "max_eval_frames": None},
                                                  "base": base, "n_cells": 205}))
    for i, b in enumerate((base, base, "other")):
        (study / "cells" / f"c{i}.json").write_text(json.dumps({"base": b}))
    (study / "lr.json").write_text(json.dumps({"base": base, "domains": ["textureless"], "seed": 42, "rule": "best val",
                                               "methods": {"lora": {"lr": 1e-3, "grid": {"0.001": 0.47}}}}))
    test = {"name": "LoRA r 8 - decoder-only", "diff": {"mean": 0.004, "low": -0.01, "high": 0.02}, "p_holm": 0.8,
            "significant": False, "bootstrap": {"low": -0.005, "high": 0.012}}
    main = {"title": "Main", "reference": "repsam-rgb", "domains": ["tabletop"], "rows": [], "significance": [],
            "control": {"verdict": "**LoRA r 8 does NOT beat decoder-only**", "tests": [test]}}
    moved = {"lora__tabletop": {"row": "LoRA r 8", "domain": "tabletop", "seed": 42, "split": "test",
                                "cka": {"0": 0.99, "1": 0.9}}}
    (study / "tables.json").write_text(json.dumps({"main": main, "_moved": moved}))
    monkeypatch.setattr(tables, "RESULTS", tmp_path)
    text = "\n".join(tables.experiments(fake_shipped(tables)))
    assert "**Progress: 2 of 205 cells done**" in text and "Steps: --steps 50 given." in text  # other weights left out
    assert "lora 0.001 (grid 0.001: 0.470)" in text and "every frame" in text and "a 256 px input" in text
    assert "| LoRA r 8 - decoder-only | +0.40 | [-1.00, +2.00] | 0.8 | [-0.50, +1.20] |" in text
    assert "| 1 | 0.1 |" in text  # 1 - CKA of block 1


def test_the_study_findings_reach_the_results_doc_summary(tables, tmp_path, monkeypatch):
    base = "sam-tiny@sha256:00000000000000aa@256px"
    study = tmp_path / "experiments" / "study"
    (study / "cells").mkdir(parents=True)
    (study / "suite.json").write_text(json.dumps({"suite": {"name": "study", "design": "study", "steps": 50,
                                                            "seeds": [42]}, "base": base, "n_cells": 205}))
    (study / "cells" / "c0.json").write_text(json.dumps({"base": base}))
    findings = {"rule": "per domain, Holm", "family_size": 3,
                "questions": [{"statement": "Encoder adaptation beats decoder-only: tabletop: holds (Δ +0.43)."}],
                "markdown": ["- Encoder adaptation beats decoder-only: tabletop: holds (Δ +0.43).", "",
                             "| question | domain |", "|---|---|", "| LoRA r 8 − decoder-only | tabletop |"]}
    sig = [{"name": "repsam vs + depth", "diff": {"mean": -0.012}, "p_holm": 0.01, "significant": True},
           {"name": "repsam vs + edge (lambda=0.5)", "diff": {"mean": 0.001}, "p_holm": 0.9, "significant": False}]
    ablation = {"title": "Ablations of RepSAM", "reference": "repsam", "domains": ["transparent"], "rows": [],
                "significance": sig}
    moved = {"a": {"row": "LoRA r 8", "domain": "tabletop", "seed": 42, "cka": {"0": 1.0, "1": 0.999, "2": 0.99}},
             "b": {"row": "repsam-rgb", "domain": "tabletop", "seed": 42, "cka": {"0": 0.98, "1": 0.999, "2": 0.999}}}
    (study / "tables.json").write_text(json.dumps({"_findings": findings, "ablation": ablation, "_moved": moved}))
    monkeypatch.setattr(tables, "RESULTS", tmp_path)
    text = "\n".join(tables.experiments(fake_shipped(tables)))
    assert "#### What the study shows, per domain" in text and "| LoRA r 8 − decoder-only | tabletop |" in text
    block = "\n".join(tables.study_summary(fake_shipped(tables), study))
    assert block in text  # the results doc prints the summary at the head of the study's section
    assert "What the study shows so far (1 of 205 cells; per domain, Holm; family of 3;" in block
    assert "- Encoder adaptation beats decoder-only: tabletop: holds (Δ +0.43)." in block
    assert ("- Ablations of RepSAM (on transparent, Holm over its 2 comparisons): + depth − repsam +1.20 points "
            "(Holm p 0.01) differ from repsam; the other 1 rows do not.") in block
    assert "What the study shows so far (1 of 205" in block  # 1 of 205: still running
    assert "at most 0.02 (block 0, repsam-rgb on tabletop); the deepest third of the blocks moved more than the " \
        "shallowest third in 1 of the 2 adapters." in block
    assert "STALE" not in block  # made on the shipped weights (fake_shipped's identity)
    other = "\n".join(tables.study_summary(fake_shipped(tables, identity="sam-tiny@sha256:00000000000000bb"), study))
    assert "**STALE: made on" in other
    (study / "tables.json").write_text(json.dumps({}))
    assert "has no tables yet" in "\n".join(tables.study_summary(fake_shipped(tables), study))


def test_adapter_motion_names_the_row_that_moved_the_encoder_least(tables, tmp_path):
    def row(label, method, rel, miou):
        return {"row": label, "method": method, "encoder params": 1000, "lr": 3e-4, "mean |dW|/|W|": rel / 10,
                "max |dW|/|W|": rel / 5, "sum |dW| / LoRA's": rel, "point mIoU (study)": miou}

    path = tmp_path / "motion.json"
    assert tables.adapter_motion(fake_shipped(tables), path) == []  # before the benchmark has run
    d = {"domain": "textureless", "seed": 42, "steps": 50, "base": "sam-tiny@sha256:00000000000000aa",
         "machine": {"cpu": "Test CPU"}, "decoder_only_point_miou": 0.4546,
         "rows": [row("LoRA r 8", "lora", 1.0, 0.461), row("adalora", "adalora", 0.104, 0.4548),
                  row("vera", "vera", 3.03, 0.469)]}
    path.write_text(json.dumps(d))
    text = "\n".join(tables.adapter_motion(fake_shipped(tables), path))
    assert "| adalora | 1,000 | 0.0003 | 1.04e-02 | 2.08e-02 | 0.10 | 0.4548 |" in text
    assert "adalora moved the encoder least: 0.10× as far as LoRA r 8, and its point mIoU is +0.0002 from " \
        "decoder-only's. PEFT's AdaLoRA starts its singular values E at zero" in text
    assert "Test CPU" in text and "STALE" not in text
    d["rows"] = d["rows"][::2]  # without AdaLoRA: the least-moving row is named, with no AdaLoRA explanation
    path.write_text(json.dumps(d))
    text = "\n".join(tables.adapter_motion(fake_shipped(tables), path))
    assert "LoRA r 8 moved the encoder least: 1.00×" in text and "AdaLoRA" not in text
    d["base"] = "sam-tiny@sha256:00000000000000bb"  # made on other weights
    path.write_text(json.dumps(d))
    assert "STALE" in "\n".join(tables.adapter_motion(fake_shipped(tables), path))


def test_readme_results_line_marks_the_synthetic_suite_stale_only_on_other_weights(tables):
    suite = json.loads((tables.RESULTS / "experiments" / "synthetic" / "suite.json").read_text())
    (made_on,) = tables.recorded_ids(suite)
    shipped = fake_shipped(tables)
    assert "`synthetic` suite (**STALE**: retired weights" in tables.readme_block(shipped)
    shipped.identity = made_on  # as if the suite had been rerun on the shipped weights
    assert "`synthetic` suite, grasping" in tables.readme_block(shipped)


def test_study2_shows_its_plan_stages_and_interim_verdicts(tables, tmp_path, monkeypatch):
    base = "sam-tiny@sha256:00000000000000aa@256px"
    s2 = tmp_path / "experiments" / "study2"
    (s2 / "lr").mkdir(parents=True)
    (s2 / "cka").mkdir()
    (s2 / "suite.json").write_text(json.dumps({"suite": {"name": "study2", "design": "study2", "steps": 50,
                                                         "seeds": [42, 123], "domains": ["transparent", "tabletop"]},
                                               "base": base, "n_cells": 295}))
    (s2 / "cka" / "transparent.json").write_text(json.dumps({"base": base, "report": {"config": {
        "independent_seeds": True}}}))
    (s2 / "lr" / "lora__transparent__lr0.001__s42.json").write_text(json.dumps({"base": base}))
    monkeypatch.setattr(tables, "RESULTS", tmp_path)
    text = "\n".join(tables.experiments(fake_shipped(tables)))
    assert "PLAN.md" in text and "CKA for the plans: 1 of 2 domains measured (independent seeds: transparent)" in text
    assert "Learning-rate stage: 1 trial(s) done, not finished yet." in text and "Interim: 0 of 295 cells" in text
    (s2 / "lr.json").write_text(json.dumps({"base": base, "domains": ["transparent"], "seeds": [42, 123], "rule": "r",
                                            "methods": {"repsam": {"lr": 3.33e-3, "edge_wins": True,
                                                                   "grid": {"0.001": 0.4, "0.00333": 0.45}}}}))
    (s2 / "tables.json").write_text(json.dumps({"_study2": {"markdown": ["**Interim: 3 of 295 cells have landed**",
                                                                         "| q | transparent | untested |"]}}))
    text = "\n".join(tables.experiments(fake_shipped(tables)))
    assert "repsam 0.00333 (curve 0.001: 0.400, 0.00333: 0.450, edge still wins)" in text
    assert "**Interim: 3 of 295 cells have landed**" in text and "| q | transparent | untested |" in text


def test_cpu_backends_table_is_written_from_bench_backends_json(tables, tmp_path, monkeypatch):
    row = {"model": "sam-tiny (shipped)", "backend": "torch fp32", "embed ms": 1000.0, "speed vs torch": 1.0,
           "GFLOP/s": 24.1, "max |emb - torch|": 0.0, "point mIoU": 0.5, "d point mIoU": 0.0, "ships": False,
           "note": "torch 2.13"}
    fast = {**row, "backend": "onnxruntime fp32", "embed ms": 500.0, "speed vs torch": 2.0, "GFLOP/s": 48.2,
            "max |emb - torch|": 1e-5, "point mIoU": 0.499, "d point mIoU": -0.001, "ships": True, "note": ""}
    (tmp_path / "bench_backends.json").write_text(json.dumps({
        "command": "python bench/bench_backends.py", "cpu": "AMD EPYC", "machine": {"load_avg": [1.0, 2.0, 3.0]},
        "rule_miou_loss": 0.005, "test_frames": 5, "domains": ["tabletop"], "rows": [row, fast]}))
    monkeypatch.setattr(tables, "RESULTS", tmp_path)
    text = "\n".join(tables.backends(fake_shipped(tables)))
    assert "| sam-tiny (shipped) | onnxruntime fp32 | 500 | 2.00× | 48.2 | 1e-05 | 0.499 | -0.001 | yes |" in text
    assert "| 1.00× | 24.1 | 0 | 0.500 | +0.000 | no |" in text
    assert "| sam-tiny (shipped) | torch fp32 | 1000 | 1.00× |" in text and "load average 1.0/2.0/3.0" in text
    monkeypatch.setattr(tables, "RESULTS", tmp_path / "none")
    assert "Not measured yet" in "\n".join(tables.backends(fake_shipped(tables)))


def test_cpu_backends_table_shows_the_time_relative_to_metas_predictor_and_the_goal(tables, tmp_path, monkeypatch):
    base = {"model": "ViT-B size (random:sam-vit-b)", "GFLOP/s": 24.0, "point mIoU": None, "d point mIoU": None,
            "ships": False, "note": ""}
    rows = [{**base, "backend": "torch fp32", "embed ms": 40000.0, "speed vs torch": 1.0, "max |emb - torch|": 0.0,
             "time vs Meta": 1.01, "max |emb - Meta|": 0.02},
            {**base, "backend": "openvino fp32", "embed ms": 19000.0, "speed vs torch": 40 / 19,
             "max |emb - torch|": 1e-5, "time vs Meta": 0.48, "max |emb - Meta|": 0.021},
            {**base, "backend": "Meta SamPredictor (segment_anything)", "embed ms": 39700.0, "speed vs torch": 40 / 39.7,
             "max |emb - torch|": 0.02, "time vs Meta": 1.0, "max |emb - Meta|": 0.0}]
    doc = {"command": "python bench/bench_backends.py", "cpu": "AMD EPYC", "machine": {"load_avg": [1.0, 2.0, 3.0]},
           "rule_miou_loss": 0.005, "test_frames": 5, "domains": ["tabletop"], "rows": rows}
    (tmp_path / "bench_backends.json").write_text(json.dumps(doc))
    monkeypatch.setattr(tables, "RESULTS", tmp_path)
    text = "\n".join(tables.backends(fake_shipped(tables)))
    assert "| max abs emb diff | time / Meta's | max abs emb diff vs Meta | point mIoU |" in text
    assert "| openvino fp32 | 19000 | 2.11× | 24.0 | 1e-05 | 0.48 | 0.021 |  |  | n/a |" in text
    assert "| Meta SamPredictor (segment_anything) | 39700 | 1.01× | 24.0 | 0.02 | 1.00 | 0 |" in text
    assert "**met**: the fastest backend, openvino fp32, takes 0.48× Meta's time" in text
    rows[1]["time vs Meta"] = 0.62
    (tmp_path / "bench_backends.json").write_text(json.dumps(doc))
    text = "\n".join(tables.backends(fake_shipped(tables)))
    assert "**not met**: the fastest backend, openvino fp32, takes 0.62× Meta's time" in text
    # a run without Meta's rows keeps the old columns and states no goal
    for r in rows:
        r["time vs Meta"] = r["max |emb - Meta|"] = None
    (tmp_path / "bench_backends.json").write_text(json.dumps(doc))
    text = "\n".join(tables.backends(fake_shipped(tables)))
    assert "time / Meta's" not in text and "Goal (issue #39" not in text

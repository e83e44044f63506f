"""The smoke suite end to end (CKA -> RankPlan -> equal budgets -> cells -> tables), and resuming it."""

from __future__ import annotations

import json

from backend.study.experiments import run_suite
from backend.study.suite import SUITES, variants


def test_variants_cover_the_tables():
    rows = {v.label: v for v in variants()}
    assert {"repsam", "repsam-rgb", "w/o CKA (uniform LoRA)", "w/o edge", "lambda=1"} <= set(rows)
    assert rows["repsam"].depth and not rows["repsam-rgb"].depth and rows["w/o edge"].edge_weight == 0


def test_smoke_suite_end_to_end_and_resume(tmp_path):
    from dataclasses import replace

    lines = []
    suite = replace(SUITES["smoke"], keep_adapter_seed=42, moved_rows=("lora",), moved_images=2)
    tables = run_suite(suite, out=tmp_path, threads=1, log=lines.append)
    cells = sorted((tmp_path / "cells").glob("*.json"))
    cell_lines = [ln for ln in lines if ln.startswith("[") and not ln.startswith("[moved]")]
    assert len(cells) == 4 and len(cell_lines) == 4  # zero-shot, lora, repsam, repsam-rgb on toy, seed 42
    kept = tmp_path / "adapters" / "lora__toy__s42"  # the kept seed's adapters, without checkpoints
    assert (kept / "adapter" / "adapter_config.json").exists() and not (kept / "checkpoint.pt").exists()
    moved = json.loads((tmp_path / "moved" / "lora__toy.json").read_text())
    assert len(moved["cka"]) == 12 and all(0 <= v <= 1 + 1e-6 for v in moved["cka"].values())
    assert "Which blocks moved" in (tmp_path / "tables.md").read_text()
    inst = json.loads(cells[0].read_text())["eval"]["datasets"]["toy"]
    assert len(inst["instances"]["frame"]) == len(inst["instances"]["point_iou"]) == inst["n_instances"] > 0
    plan = json.loads((tmp_path / "cka" / "toy.json").read_text())
    assert len(plan["rho"]) == 12 and set(plan["plans"]["regimes"].values()) <= {4, 8, 16}
    by = {json.loads(c.read_text())["variant"]: json.loads(c.read_text()) for c in cells}
    assert by["repsam"]["trainable"]["encoder"] == plan["budget"]
    assert abs(by["lora"]["trainable"]["encoder"] - plan["budget"]) <= 768 * 12 // 2  # closest uniform rank
    assert by["repsam"]["trainable"]["depth"] > 0 and by["zero-shot"]["trainable"]["total"] == 0
    main = {r["label"]: r for r in tables["main"]["rows"]}
    assert set(main) == {"zero-shot", "lora", "repsam"} and tables["main"]["significance"] is None
    md = (tmp_path / "tables.md").read_text()
    assert "| repsam-rgb |" in md and "Significance" in md
    mtimes = [c.stat().st_mtime_ns for c in cells]
    again = []
    run_suite(suite, out=tmp_path, threads=1, log=again.append)
    assert again == [] and [c.stat().st_mtime_ns for c in cells] == mtimes
    assert not (tmp_path / "work" / "runs" / "lora__toy__s42").exists()  # run folders removed by default

    # A cell made with another rank plan (e.g. before an allocation rule changed) is redone; the others are kept.
    stale = tmp_path / "cells" / "repsam__toy__s42.json"
    rec = json.loads(stale.read_text())
    rec["config"]["adapter"]["ranks"] = {k: 1 for k in rec["config"]["adapter"]["ranks"]}
    stale.write_text(json.dumps(rec))
    third = []
    run_suite(suite, out=tmp_path, threads=1, log=third.append)
    assert len(third) == 1 and third[0].split("]")[1].startswith(" repsam / toy")
    assert json.loads(stale.read_text())["adapter"]["ranks"] == {str(k): v for k, v in plan["plans"]["regimes"].items()}


def test_cells_of_other_base_weights_are_redone_not_mixed(tmp_path):
    from dataclasses import replace

    from backend.models.embedded import save_embedded
    from backend.models.registry import build_model
    from backend.study.suite import base_identity

    import torch

    torch.manual_seed(3)
    save_embedded(build_model("sam-tiny"), {"model": "sam-tiny", "step": 1}, root=tmp_path / "w")
    weights = tmp_path / "w" / "sam-tiny.safetensors"
    suite = replace(SUITES["smoke"], weights=str(weights), main_methods=("zero-shot",))
    first = base_identity(suite)
    assert first.startswith("sam-tiny@sha256:")
    lines = []
    run_suite(suite, out=tmp_path / "out", threads=1, log=lines.append)
    n_first = len(lines)
    assert n_first >= 1
    cell = next((tmp_path / "out" / "cells").glob("zero-shot__*.json"))
    assert json.loads(cell.read_text())["base"] == first
    torch.manual_seed(4)
    save_embedded(build_model("sam-tiny"), {"model": "sam-tiny", "step": 2}, root=tmp_path / "w")  # new weights
    assert base_identity(suite) != first
    again = []
    run_suite(suite, out=tmp_path / "out", threads=1, log=again.append)
    assert len(again) == n_first  # every cell redone on the new weights
    assert json.loads(cell.read_text())["base"] == base_identity(suite)
    assert json.loads((tmp_path / "out" / "cka" / "toy.json").read_text())["base"] == base_identity(suite)
    assert base_identity(suite) in (tmp_path / "out" / "tables.md").read_text()


def test_a_row_that_trains_another_rows_adapter_is_copied_not_trained_again(tmp_path, monkeypatch):
    """A uniform rank plan (the calibrated CKA gives one on textureless and transparent) makes the inverted and
    shuffled controls the same adapter as repsam-rgb: their cells are copied from it and the tables say so."""
    from dataclasses import replace

    import backend.study.plans as plans_mod

    uniform = {b: 8 for b in range(12)}
    plans = {"shapes": [[(128, 384), (128, 128)]] * 12, "budget": 8 * 12 * (128 + 384 + 128 + 128),
             "plans": {"regimes": uniform, "inverted": uniform, "random": dict(uniform), "proportional": uniform},
             "shifted": list(range(12))}
    monkeypatch.setattr(plans_mod, "domain_plans", lambda *a, **k: plans)  # every stage reads plans through it
    suite = replace(SUITES["smoke"], design="study", main_methods=("zero-shot", "decoder-only"), steps=1)
    run_suite(suite, out=tmp_path, threads=1, log=lambda s: None)
    cells = {json.loads(p.read_text())["variant"]: json.loads(p.read_text()) for p in (tmp_path / "cells").glob("*.json")}
    assert len(cells) == 8
    # uniform LoRA matched to a uniform r 8 plan's budget is LoRA r 8 (same method, same config): copied
    assert cells["LoRA at plan budget"]["same_as"] == "LoRA r 8" and cells["LoRA at plan budget"]["seconds"] == 0.0
    for row in ("ranks: inverted", "ranks: shuffled", "ranks: proportional"):
        assert cells[row]["same_as"] == "repsam-rgb" and cells[row]["seconds"] == 0.0
        assert cells[row]["eval"] == cells["repsam-rgb"]["eval"] and cells[row]["variant"] == row
    assert "same_as" not in cells["repsam-rgb"] and "same_as" not in cells["LoRA r 8"]  # another method: trained
    text = (tmp_path / "tables.md").read_text()
    assert "- ranks: inverted on toy: the same adapter as repsam-rgb there" in text

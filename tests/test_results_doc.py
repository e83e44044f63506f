"""docs/results.md and README's results block are what scripts/readme_tables.py writes from the result JSON, and
its weights stamps mark tables of other weights STALE (pure file reading: no model, no torch)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tables():
    spec = importlib.util.spec_from_file_location("readme_tables", ROOT / "scripts" / "readme_tables.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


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

"""The tables from hand-made cells (no training): the positive-control family and its plain verdict, the paired
frame bootstrap beside the seed t-test, Holm per family, exact encoder parameters per domain."""

from __future__ import annotations

import numpy as np
import pytest

from backend.study.suite import SUITES, variants
from backend.study.tables import STUDY_TABLES, build_tables, to_markdown, write_tables

DOMAINS = ("textureless", "tabletop")
FRAMES = np.repeat(np.arange(40), 3)  # 40 test frames, 3 instances each


def _cell(label, method, domain, seed, ious, enc):
    m = float(np.mean(ious))
    scores = {"miou": m, "bf1_2px": m, "bf1_diag": m}
    return {"variant": label, "method": method, "domain": domain, "seed": seed, "seconds": 1.0,
            "trainable": {"encoder": enc, "total": enc + 100},
            "eval": {"datasets": {domain: {"point": scores, "box": scores,
                                           "instances": {"frame": FRAMES.tolist(), "point_iou": list(ious),
                                                         "box_iou": list(ious)}}}}}


def _cells(gain: dict[str, float], noise: float, enc: dict[str, dict[str, int]]):
    """Cells of the study's main rows: frame difficulty shared by all rows, `gain[label]` added on top, seed
    noise of std `noise` per (row, domain, seed)."""
    rng = np.random.default_rng(0)
    hard = {d: rng.normal(0.5, 0.15, 40)[FRAMES] for d in DOMAINS}
    rows = {v.label: v for v in variants(design="study", main_methods=SUITES["study"].main_methods)}
    out = []
    for label, g in gain.items():
        for d in DOMAINS:
            for s in (42, 123, 456, 789, 1024):
                ious = np.clip(hard[d] + g + rng.normal(0, noise) + rng.normal(0, 0.01, FRAMES.size), 0, 1)
                out.append(_cell(label, rows[label].method, d, s, ious, enc.get(label, {}).get(d, 0)))
    return out


def _tables(cells):
    return build_tables(cells, variants=variants(design="study", main_methods=SUITES["study"].main_methods),
                        domains={"main": DOMAINS, "ablation": ("textureless",)}, spec=STUDY_TABLES)


def test_lora_clearly_above_decoder_only_is_said_so_and_every_adapter_is_compared_with_it():
    enc = {"repsam-rgb": {"textureless": 86016, "tabletop": 73728}, "LoRA r 8": {"textureless": 73728,
                                                                                  "tabletop": 73728}}
    t = _tables(_cells({"decoder-only": 0.0, "LoRA r 8": 0.05, "repsam-rgb": 0.06, "vera": 0.0, "zero-shot": -0.2},
                       noise=0.003, enc=enc))["main"]
    ctrl = {x["a"]: x for x in t["control"]["tests"]}
    assert set(ctrl) == {"LoRA r 8", "repsam-rgb", "vera"}  # encoder adapters only (not zero-shot, not itself)
    assert ctrl["LoRA r 8"]["significant"] and ctrl["LoRA r 8"]["diff"]["mean"] == pytest.approx(0.05, abs=0.01)
    boot = ctrl["LoRA r 8"]["bootstrap"]
    assert boot["n_frames"] == 80 and 0 < boot["low"] < 0.05 < boot["high"] and boot["significant"]
    assert not ctrl["vera"]["significant"]  # no gain: the seed test does not invent one
    # (the frame bootstrap holds the trained models fixed, so a seed-level offset can pass it: both are shown)
    assert "beats decoder-only" in t["control"]["verdict"] and "NOT" not in t["control"]["verdict"]
    rows = {r["label"]: r for r in t["rows"]}
    assert rows["repsam-rgb"]["trainable_encoder"] == {"textureless": 86016, "tabletop": 73728}  # per domain
    sig = {x["b"]: x for x in t["significance"]}
    assert set(sig) == {"decoder-only", "LoRA r 8", "vera", "zero-shot"}  # RepSAM-RGB vs every other row
    p = sorted(x["p"] for x in sig.values())
    assert max(x["p_holm"] for x in sig.values()) >= p[-1]  # Holm never lowers a p-value
    md = to_markdown({"main": t})
    assert "86,016 / 73,728" in md and "Gain over decoder-only" in md and "frame bootstrap" in md


def test_lora_within_seed_noise_of_decoder_only_is_said_plainly():
    t = _tables(_cells({"decoder-only": 0.0, "LoRA r 8": 0.004, "repsam-rgb": 0.0}, noise=0.02, enc={}))["main"]
    assert "does NOT beat decoder-only" in t["control"]["verdict"] and "seed noise" not in t["control"]["verdict"]
    assert "does NOT beat decoder-only" in to_markdown({"main": t})


def test_no_control_row_no_control_family_and_missing_instances_give_no_bootstrap():
    cells = _cells({"LoRA r 8": 0.05, "repsam-rgb": 0.0}, noise=0.01, enc={})
    for c in cells:
        for ds in c["eval"]["datasets"].values():
            ds.pop("instances")  # cells written before per-instance scores were kept
    t = _tables(cells)["main"]
    assert t["control"] is None and t["significance"][0]["bootstrap"] is None


def test_write_tables_records_steps_source_and_lrs(tmp_path):
    import json
    from dataclasses import replace

    from backend.data.imageio import write_json

    suite = replace(SUITES["study"], domains=DOMAINS, ablation_domains=("textureless",), lr_domains=("textureless",))
    for c in _cells({"decoder-only": 0.0, "LoRA r 8": 0.05}, noise=0.003, enc={}):
        write_json(tmp_path / "cells" / f"{c['variant']}__{c['domain']}__s{c['seed']}.json", c)
    write_json(tmp_path / "lr.json", {"base": None, "domains": ["textureless"], "seed": 42, "rule": "best val",
                                      "methods": {"lora": {"lr": 3e-4}, "decoder-only": {"lr": 1e-3}}})
    write_json(tmp_path / "moved" / "LoRA_r_8__textureless.json",
               {"row": "LoRA r 8", "domain": "textureless", "seed": 42, "split": "test", "cka": {"0": 0.99, "1": 0.7}})
    tables = write_tables(tmp_path, suite=suite, variants=variants(design="study", main_methods=suite.main_methods))
    md = (tmp_path / "tables.md").read_text()
    assert "placeholder" in md and "lora 0.0003" in md and "| 1 | 0.3 |" in md
    assert {r["label"]: r.get("lr") for r in tables["main"]["rows"]}["LoRA r 8"] == 3e-4
    assert json.loads((tmp_path / "tables.json").read_text())["_moved"]["LoRA_r_8__textureless"]["cka"]["1"] == 0.7

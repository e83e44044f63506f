"""The study's questions per domain, from hand-made cells (no training): identical adapters are said to be the
same and left out of the family, budgets are compared exactly, Holm runs over the whole family, and the
statement says what the numbers say (a paired gain is read with its paired effect size, never against the unpaired seed std)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from backend.study.findings import QUESTIONS, study_findings
from backend.study.suite import SUITES, variants

FRAMES = np.repeat(np.arange(40), 3)  # 40 test frames, 3 instances each
SEEDS = (42, 123, 456, 789, 1024)


def _cell(label, domain, seed, ious, enc):
    m = float(np.mean(ious))
    return {"variant": label, "domain": domain, "seed": seed, "trainable": {"encoder": enc, "total": enc + 100},
            "eval": {"datasets": {domain: {"point": {"miou": m},
                                           "instances": {"frame": FRAMES.tolist(), "point_iou": list(ious)}}}}}


def _study(spec: dict[str, dict[str, tuple[float, int]]], *, noise: float, same: dict[str, str] | None = None,
           seeds=SEEDS):
    """spec[domain][row] = (gain, encoder params). Rows named in `same` copy another row's cells (same adapter)."""
    rng = np.random.default_rng(1)
    out = []
    for d, rows in spec.items():
        hard = rng.normal(0.5, 0.15, 40)[FRAMES]
        made: dict[tuple[str, int], np.ndarray] = {}
        for label, (gain, enc) in rows.items():
            for s in seeds:
                twin = (same or {}).get(f"{label}@{d}")
                ious = made[(twin, s)] if twin else \
                    np.clip(hard + gain + rng.normal(0, noise) + rng.normal(0, 0.01, FRAMES.size), 0, 1)
                made[(label, s)] = ious
                out.append(_cell(label, d, s, ious, enc))
    return out


def test_question_rows_are_the_study_suites_rows():
    labels = {v.label for v in variants(design="study", main_methods=SUITES["study"].main_methods)}
    assert {x for _, a, b, _ in QUESTIONS for x in (a, b)} <= labels


def test_uniform_plan_domain_is_the_same_adapter_and_the_shifted_domain_is_tested_with_its_budget():
    lora, plan = 73728, 132096
    spec = {"textureless": {"decoder-only": (0.0, 0), "LoRA r 8": (0.03, lora), "repsam-rgb": (0.0, lora),
                            "ranks: inverted": (0.0, lora)},
            "tabletop": {"decoder-only": (0.0, 0), "LoRA r 8": (0.03, lora), "repsam-rgb": (0.06, plan),
                         "ranks: inverted": (0.0, plan)}}
    same = {"repsam-rgb@textureless": "LoRA r 8", "ranks: inverted@textureless": "repsam-rgb"}
    f = study_findings(_study(spec, noise=0.003, same=same), ("textureless", "tabletop"))
    q = {x["key"]: {r["domain"]: r for r in x["per_domain"]} for x in f["questions"]}
    assert q["plan_vs_uniform"]["textureless"]["identical"] and "p" not in q["plan_vs_uniform"]["textureless"]
    top = q["plan_vs_uniform"]["tabletop"]
    assert not top["identical"] and not top["equal_budget"] and (top["params_a"], top["params_b"]) == (plan, lora)
    assert top["significant"] and top["diff"]["mean"] == pytest.approx(0.03, abs=0.01)
    assert top["bootstrap"]["n_frames"] == 40 and top["bootstrap"]["significant"]
    assert q["order_inverted"]["tabletop"]["equal_budget"] and q["order_inverted"]["tabletop"]["significant"]
    # family: every tested (question, domain), identical pairs left out; Holm never lowers a p-value
    tested = [r for x in q.values() for r in x.values() if "p" in r]
    assert f["family_size"] == len(tested) == 4  # control x 2, plan on tabletop, inverted on tabletop
    assert all(r["p_holm"] >= r["p"] for r in tested)
    st = {x["key"]: x["statement"] for x in f["questions"]}
    assert "textureless: the same adapter (identical scores in 5 seeds)" in st["plan_vs_uniform"]
    assert "tabletop: holds" in st["plan_vs_uniform"] and "1.79× the encoder parameters (132,096 vs 73,728)" in \
        st["plan_vs_uniform"]
    assert "not measured yet" in st["order_shuffled"]  # no shuffled cells at all
    assert "× the encoder parameters" not in st["control"]  # decoder-only has no encoder parameters to compare
    json.dumps(f, allow_nan=False)  # tables.json-ready
    assert any("| repsam-rgb − LoRA r 8 | tabletop | 5 | 132,096 / 73,728 |" in line for line in f["markdown"])


def test_no_difference_is_not_shown_and_a_significant_gain_below_the_seed_noise_says_so():
    # identical seed offsets for both rows (paired), so a small gain is significant while each row's seed std is large
    rng = np.random.default_rng(3)
    offsets = {s: rng.normal(0, 0.03) for s in SEEDS}
    hard = rng.normal(0.5, 0.15, 40)[FRAMES]
    cells = []
    for label, gain, enc in (("decoder-only", 0.0, 0), ("LoRA r 8", 0.008, 73728), ("repsam-rgb", 0.008, 73728)):
        for s in SEEDS:
            jitter = rng.normal(0, 0.001) if label != "decoder-only" else 0.0
            cells.append(_cell(label, "tabletop", s, np.clip(hard + offsets[s] + gain + jitter, 0, 1), enc))
    f = study_findings(cells, ("tabletop",))
    q = {x["key"]: x for x in f["questions"]}
    ctrl = q["control"]["per_domain"][0]
    # the gain is below each row's own spread over seeds but the pairs move together: it is read paired (d_z), and
    # no sentence compares it with the unpaired seed std
    row_std = max(np.std([c["eval"]["datasets"]["tabletop"]["point"]["miou"] for c in cells if c["variant"] == v], ddof=1)
                  for v in ("decoder-only", "LoRA r 8"))
    assert ctrl["significant"] and row_std > abs(ctrl["diff"]["mean"]) and ctrl["d_z"] > 3 and ctrl["wins"] == 5
    assert "tabletop: holds (Δ" in q["control"]["statement"] and "seed std" not in q["control"]["statement"]
    assert "paired d_z" in q["control"]["statement"]
    plan = q["plan_vs_uniform"]["per_domain"][0]
    assert not plan["identical"] and not plan["significant"] and "tabletop: not shown" in q["plan_vs_uniform"]["statement"]


def test_one_paired_seed_is_pending_not_tested():
    spec = {"tabletop": {"decoder-only": (0.0, 0), "LoRA r 8": (0.05, 73728)}}
    f = study_findings(_study(spec, noise=0.003, seeds=(42,)), ("tabletop",))
    ctrl = f["questions"][0]
    assert "p" not in ctrl["per_domain"][0] and "tabletop: pending (1 paired seed(s))" in ctrl["statement"]
    assert f["family_size"] == 0

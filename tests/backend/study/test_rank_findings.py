"""Study round two's findings from hand-made cells with known answers: a paired gain is supported, the same adapter is
untested, a null comparison states the effect it could have detected, the shuffles are averaged into one side, and the
edge-loss trend test finds a known slope."""

from __future__ import annotations

import json

import numpy as np
import pytest

from backend.study.rank_findings import edge_trend, rank_findings, rank_findings_markdown

FRAMES = np.repeat(np.arange(40), 3)
SEEDS = (42, 123, 456, 789, 1024, 2000, 2001, 2002, 2003, 2004)


def _cell(label, domain, seed, ious, enc=46080):
    return {"variant": label, "domain": domain, "seed": seed,
            "trainable": {"encoder": enc, "decoder": 756340, "depth": 0, "total": enc + 756340},
            "eval": {"datasets": {domain: {"point": {"miou": float(np.mean(ious))},
                                           "instances": {"frame": FRAMES.tolist(), "point_iou": list(ious)}}}}}


def _cells(gains: dict[str, float], *, domain="transparent", seeds=SEEDS, jitter=0.002, same=None):
    rng = np.random.default_rng(7)
    hard = rng.normal(0.5, 0.15, 40)[FRAMES]
    offsets = {s: rng.normal(0, 0.03) for s in seeds}  # each seed moves every row alike (paired)
    out = []
    for label, g in gains.items():
        for s in seeds:
            ious = np.clip(hard + offsets[s] + g + rng.normal(0, jitter), 0, 1)
            out.append(_cell(label, domain, s, ious))
    for label, twin in (same or {}).items():
        out += [{**c, "variant": label} for c in out if c["variant"] == twin]
    return out


def test_verdicts_effect_sizes_and_the_detectable_effect():
    gains = {"decoder-only": 0.0, "LoRA r 8": 0.02, "RepSAM (paper rule)": 0.03, "LoRA at paper-rule budget": 0.02,
             "paper ranks inverted": 0.03, "paper ranks shuffled 1": 0.025, "paper ranks shuffled 2": 0.035,
             "paper ranks shuffled 3": 0.03, "ranks: proportional": 0.0}
    cells = _cells(gains, same={"RepSAM (calibrated rule)": "LoRA r 8", "LoRA at calibrated-rule budget": "LoRA r 8"})
    f = rank_findings(cells, ("transparent",), expected={"transparent": 10})
    q = {x["key"]: x["per_domain"][0] for x in f["questions"]}
    assert q["control"]["verdict"] == "supported" and q["control"]["d_z"] > 3 and q["control"]["wins"] == 10
    assert q["paper_vs_budget"]["verdict"] == "supported"
    assert q["paper_vs_budget"]["diff"]["mean"] == pytest.approx(0.01, abs=0.003)
    assert q["calibrated_vs_budget"]["verdict"] == "untested" and "p" not in q["calibrated_vs_budget"]
    assert q["proportional_vs_lora8"]["verdict"] == "reversed"
    sh = q["order_shuffled"]
    assert sh["b"] == [f"paper ranks shuffled {k}" for k in (1, 2, 3)] and sh["mean_b"] == pytest.approx(
        np.mean([q["order_inverted"]["mean_a"] - 0.005, q["order_inverted"]["mean_a"] + 0.005,
                 q["order_inverted"]["mean_a"]]), abs=0.002)  # the side is the mean of the three shuffles
    inv = q["order_inverted"]
    assert inv["verdict"] == "not supported" and inv["mde"] is not None and inv["mde"] > inv["mde_unadjusted"] > 0
    assert abs(inv["diff"]["mean"]) < inv["mde"]  # what it could have seen is stated beside a null
    assert f["family_size"] == 6 and not any(r["interim"] for x in f["questions"] for r in x["per_domain"])
    assert inv["params_a"]["total"] == 46080 + 756340  # every trained part counted
    assert sh["bootstrap"] is not None and "p_holm" in sh["bootstrap"]
    md = "\n".join(rank_findings_markdown(f))
    assert "| RepSAM (paper rule) − mean of 3 shuffles | transparent | 10 |" in md and "untested" in md
    json.dumps(f, allow_nan=False)


def test_fewer_seeds_than_planned_is_interim_and_a_known_trend_is_found():
    cells = _cells({"LoRA r 8": 0.02, "decoder-only": 0.0}, seeds=SEEDS[:4])
    f = rank_findings(cells, ("transparent",), expected={"transparent": 10})
    assert f["questions"][0]["per_domain"][0]["interim"]
    lam = {0.0: 0.0, 0.25: -0.01, 0.5: -0.02, 1.0: -0.04}  # falls 4 points per unit lambda
    cells = _cells({f"paper rule + depth, lambda={k:g}": g for k, g in lam.items()}, seeds=SEEDS[:5], jitter=0.001)
    tr = edge_trend(cells, "transparent")
    assert tr["significant"] and tr["trend"]["slope"]["mean"] == pytest.approx(-0.04, abs=0.005)
    assert [p["lambda"] for p in tr["pairwise_vs_0.5"]] == [0.0, 0.25, 1.0] and all(
        "p_holm" in p for p in tr["pairwise_vs_0.5"])
    flat = edge_trend(_cells({f"paper rule + depth, lambda={k:g}": 0.0 for k in lam}, seeds=SEEDS[:5]), "transparent")
    assert abs(flat["trend"]["slope"]["mean"]) < 0.01
    assert edge_trend(cells, "tabletop") is None  # no cells there

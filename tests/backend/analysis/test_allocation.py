"""Rank plans: direction, budgets, fallbacks, exact parameter counts checked against what PEFT really creates."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from peft import LoraConfig, get_peft_model

from backend.analysis.allocation import (STRATEGIES, RankPlan, contiguous_fit, layer_shapes, paper_split,
                                         plan_ranks, regime_labels)
from backend.analysis.report import DEFINITIONS, LayerSimilarity, LayerSimilarityReport
from backend.errors import ConfigError
from backend.models.registry import build_model

torch.set_num_threads(1)
SIM = {i: 0.3 + 0.05 * i for i in range(12)}  # shallow blocks shifted most, as in the paper


@pytest.fixture(scope="module")
def tiny():
    return build_model("sam-tiny")


def _lora_counts(model, plan):
    peft_model = get_peft_model(model, LoraConfig(**plan.to_peft()))
    total = sum(p.numel() for n, p in peft_model.named_parameters() if p.requires_grad and "lora_" in n)
    ranks, alphas = {}, {}
    for name, mod in peft_model.named_modules():
        for t in ("attn.qkv", "attn.proj"):
            if name.endswith(t) and hasattr(mod, "r"):
                layer = int(name.split("layers.")[1].split(".")[0])
                ranks.setdefault(layer, set()).add(mod.r["default"])
                alphas.setdefault(layer, set()).add(mod.lora_alpha["default"])
    others = [n for n, p in peft_model.named_parameters() if p.requires_grad and "lora_" not in n]
    return total, ranks, alphas, others


@pytest.mark.parametrize("strategy", ["proportional", "random"])
def test_plan_counts_equal_what_peft_creates(tiny, strategy):
    plan = plan_ranks(SIM, strategy, shapes=tiny, seed=3)
    total, ranks, alphas, others = _lora_counts(build_model("sam-tiny"), plan)
    assert total == plan.trainable_params and not others
    assert {k: v.pop() for k, v in ranks.items() if len(v) == 1} == plan.ranks  # layers.1 never takes layers.11's
    assert {k: v.pop() for k, v in alphas.items()} == {k: 2 * r for k, r in plan.ranks.items()}
    assert plan.per_layer_params == {k: r * (128 + 384 + 128 + 128) for k, r in plan.ranks.items()}


def test_direction_and_budgets(tiny):
    uniform = plan_ranks(SIM, "uniform", shapes=tiny)
    assert set(uniform.ranks.values()) == {8} and uniform.trainable_params == uniform.budget == 12 * 8 * 768
    regimes = plan_ranks(SIM, "regimes", shapes=tiny)
    assert [regimes.ranks[i] for i in range(12)] == [16] * 4 + [8] * 4 + [4] * 4  # rho < .5 | < .7 | >= .7
    inverted = plan_ranks(SIM, "inverted", shapes=tiny)
    assert [inverted.ranks[i] for i in range(12)] == [4] * 4 + [8] * 4 + [16] * 4
    rnd = plan_ranks(SIM, "random", shapes=tiny, seed=1)
    assert sorted(rnd.ranks.values()) == sorted(regimes.ranks.values())
    assert rnd.trainable_params == regimes.trainable_params == inverted.trainable_params
    assert rnd.ranks != regimes.ranks and plan_ranks(SIM, "random", shapes=tiny, seed=1).ranks == rnd.ranks


def test_inverted_keeps_the_budget_when_regimes_have_unequal_lengths(tiny):
    # 1 strongly shifted block, 4 middle, 7 barely shifted (like sam-tiny's measured CKA): reversing the three
    # regime ranks would give 4 + 4*8 + 7*16 = 148 rank units against 16 + 32 + 28 = 76; mirroring keeps 76.
    sim = [0.3] + [0.6] * 4 + [0.9] * 7
    regimes = plan_ranks(sim, "regimes", shapes=tiny)
    assert [regimes.ranks[i] for i in range(12)] == [16] + [8] * 4 + [4] * 7
    inverted = plan_ranks(sim, "inverted", shapes=tiny)
    assert [inverted.ranks[i] for i in range(12)] == [4] * 7 + [8] * 4 + [16]
    assert inverted.trainable_params == regimes.trainable_params


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=12, max_size=12), st.integers(1, 4))
def test_proportional_is_monotone_powers_of_two_within_budget(values, scale):
    shapes = {i: {"attn.qkv": (128, 384), "attn.proj": (128, 128)} for i in range(12)}
    budget = scale * 8 * 12 * 768
    plan = plan_ranks(values, "proportional", shapes=shapes, budget=budget)
    r = [plan.ranks[i] for i in range(12)]
    assert all(x >= 1 and x & (x - 1) == 0 for x in r)
    assert plan.trainable_params <= budget
    order = np.argsort(values)
    for a, b in zip(order, order[1:]):  # lower similarity never gets a lower rank... up to budget rounding
        assert r[a] >= r[b] / 2
    if max(values) < 0.999:
        assert plan.trainable_params > budget / 2  # uses the budget


def test_regime_fallbacks():
    flat = [0.8] * 5 + [0.9] * 4 + [0.95] * 3  # thresholds put everything in one regime -> 3-segment fit
    labels, how = regime_labels(flat)
    assert labels == [0] * 5 + [1] * 4 + [2] * 3 and "3-segment" in how
    assert contiguous_fit(flat) == (5, 9)
    deep_shift = [0.99] * 4 + [0.95] * 4 + [0.9] * 4  # the fit ranks segments by their mean, not by position
    labels, _ = regime_labels(deep_shift)
    assert labels == [2] * 4 + [1] * 4 + [0] * 4
    labels, how = regime_labels([0.9] * 12)  # degenerate: the paper's 10/22/32 split scaled to 12 blocks
    assert labels == [0] * 4 + [1] * 4 + [2] * 4 and "paper split" in how
    assert paper_split(32) == (10, 22)
    assert "not contiguous" in regime_labels([0.4, 0.8, 0.4, 0.8, 0.6])[1]


def test_vit_h_counts_from_module_shapes():
    """NOTES.md: 7,680·r per ViT-H block; uniform r=8 is 1.97M; the 16-8-4 plan over 1-10/11-22/23-32."""
    model = build_model("sam-vit-h", device="meta")
    shapes = layer_shapes(model)
    plan = plan_ranks([0.9] * 32, "regimes", shapes=shapes)  # degenerate -> the paper's split exactly
    assert [plan.ranks[i] for i in (0, 9, 10, 21, 22, 31)] == [16, 16, 8, 8, 4, 4]
    assert plan.budget == 1_966_080 and set(plan.per_layer_params.values()) == {7680 * 16, 7680 * 8, 7680 * 4}
    assert plan.trainable_params == 7680 * (16 * 10 + 8 * 12 + 4 * 10)


def test_report_input_json_round_trip_and_errors(tiny, tmp_path):
    layers = tuple(LayerSimilarity(i, SIM[i], 0.01, 10, 100, DEFINITIONS["domain"]) for i in range(12))
    report = LayerSimilarityReport(model="random:sam-tiny", source="a", target="b", measure="domain",
                                   definition=DEFINITIONS["domain"], layers=layers, n_images=10,
                                   tokens_per_image=None, seeds=(42,), seconds=1.0)
    for strategy in (s for s in STRATEGIES if s != "calibrated"):  # calibrated needs a floor (tested below)
        plan = plan_ranks(report, strategy)  # shapes from the report's registry name
        assert plan.definition == DEFINITIONS["domain"]
        back = RankPlan.load(plan.save(tmp_path / f"{strategy}.json"))
        assert back == plan and back.to_peft() == plan.to_peft()
    with pytest.raises(ConfigError, match="shapes="):
        plan_ranks(SIM, "regimes")
    with pytest.raises(ConfigError, match="strategy"):
        plan_ranks(SIM, "greedy", shapes=tiny)
    with pytest.raises(ConfigError, match="nan"):
        plan_ranks({**SIM, 3: float("nan")}, "regimes", shapes=tiny)
    with pytest.raises(ConfigError, match="layers"):
        plan_ranks({0: 0.5}, "regimes", shapes=tiny)
    with pytest.raises(ConfigError, match="budget"):
        plan_ranks(SIM, "proportional", shapes=tiny, budget=10)
    with pytest.raises(ConfigError, match="does not exist"):
        RankPlan.load(tmp_path / "missing.json")


def _floor_report(values, shifted):
    d = DEFINITIONS["domain"]
    layers = tuple(LayerSimilarity(i, float(v), 0.01, 16, 512, d, floor=0.9, floor_std=0.01, shift=0.9 - float(v),
                                   shift_std=0.01, shift_p=0.001 if i in shifted else 0.5,
                                   shift_p_holm=0.01 if i in shifted else 1.0, shifted=i in shifted)
                   for i, v in enumerate(values))
    return LayerSimilarityReport(model="sam-tiny", source="s", target="t", measure="domain", definition=d,
                                 layers=layers, n_images=16, tokens_per_image=None, seeds=(1, 2, 3), seconds=0.0,
                                 floor_test="test")


def test_only_shifted_blocks_get_extra_rank(tiny):
    one = plan_ranks(_floor_report([0.85] * 12, {1}), "regimes", shapes=tiny)  # rho above both thresholds
    assert one.ranks[1] == 16 and all(one.ranks[k] == 4 for k in range(12) if k != 1)
    values = [0.6, 0.62, 0.8, 0.82, 0.84, 0.86, 0.88, 0.88, 0.89, 0.89, 0.9, 0.9]
    many = plan_ranks(_floor_report(values, {0, 1, 2, 3}), "regimes", shapes=tiny)
    assert {many.ranks[k] for k in (0, 1, 2, 3)} <= {16, 8} and all(many.ranks[k] == 4 for k in range(4, 12))
    assert many.ranks[0] >= many.ranks[3] and many.meta["shifted"] == [0, 1, 2, 3]
    prop = plan_ranks(_floor_report(values, {0, 1}), "proportional", shapes=tiny)
    assert prop.ranks[0] > prop.ranks[5] == 1 and prop.trainable_params <= prop.budget
    with pytest.raises(ConfigError, match="seeds"):
        untested = _floor_report(values, set())
        layers = tuple(LayerSimilarity(**{**ls.__dict__, "shifted": None}) for ls in untested.layers)
        plan_ranks(LayerSimilarityReport(**{**untested.__dict__, "layers": layers}), "regimes", shapes=tiny)


def test_paper_rule_is_verbatim_where_every_block_is_shifted_in_the_middle_band(tiny):
    """Every block shifted beyond the floor and every rho in 0.5-0.7 except a few above: the paper's rule gives its
    16 / 8 / 4 mix from the raw rho (round one's `regimes` rule collapsed this to uniform r 8)."""
    rho = [0.62, 0.6, 0.65, 0.71, 0.72, 0.66, 0.69, 0.74, 0.75, 0.8, 0.78, 0.77]  # textureless-like
    rep = _floor_report(rho, set(range(12)))
    paper = plan_ranks(rep, "paper", shapes=tiny)
    assert list(paper.ranks.values()) == [8, 8, 8, 4, 4, 8, 8, 4, 4, 4, 4, 4]
    assert "not contiguous" in paper.method and paper.meta["rule"] == "paper"
    assert set(plan_ranks(rep, "regimes", shapes=tiny).ranks.values()) == {8}  # the collapsing variant, kept
    # the calibrated rule equals the paper's where every block is shifted ...
    assert plan_ranks(rep, "calibrated", shapes=tiny).ranks == paper.ranks
    # ... and gives the least rank to a block not shifted beyond the floor, never more than the paper's
    cal = plan_ranks(_floor_report(rho, {0, 5}), "calibrated", shapes=tiny)
    assert list(cal.ranks.values()) == [8, 4, 4, 4, 4, 8, 4, 4, 4, 4, 4, 4]
    assert all(cal.ranks[k] <= paper.ranks[k] for k in range(12))
    low = _floor_report([0.3] + rho[1:], {0})
    assert plan_ranks(low, "calibrated", shapes=tiny).ranks[0] == 16  # rho < 0.5 and shifted: the paper's 16
    none = plan_ranks(_floor_report(rho, set()), "calibrated", shapes=tiny)
    assert set(none.ranks.values()) == {4} and "no measurable shift" in none.method
    # the paper's rule ignores the floor: the same plan with no block shifted
    assert plan_ranks(_floor_report(rho, set()), "paper", shapes=tiny).ranks == paper.ranks
    # every rho above 0.7: the rule says uniform r 4, and says so
    flat = plan_ranks(_floor_report([0.9] * 12, set(range(12))), "paper", shapes=tiny)
    assert set(flat.ranks.values()) == {4} and "uniform, as the rule says" in flat.method


def test_permutations_of_a_named_rule_keep_its_rank_multiset(tiny):
    rho = [0.62, 0.6, 0.65, 0.71, 0.72, 0.66, 0.69, 0.74, 0.75, 0.8, 0.78, 0.77]
    rep = _floor_report(rho, set(range(12)))
    paper = plan_ranks(rep, "paper", shapes=tiny)
    inv = plan_ranks(rep, "inverted:paper", shapes=tiny)
    assert list(inv.ranks.values()) == list(paper.ranks.values())[::-1]
    shuffles = [plan_ranks(rep, f"random:paper:{k}", shapes=tiny) for k in (1, 2, 3)]
    for sh in shuffles:
        assert sorted(sh.ranks.values()) == sorted(paper.ranks.values()) and sh.trainable_params == paper.trainable_params
        assert sh.meta["rule"] == "paper" and sh.strategy == "random"
    assert len({tuple(sh.ranks.values()) for sh in shuffles}) == 3  # three different permutations
    assert plan_ranks(rep, "random:paper:2", shapes=tiny).seed == 2
    for bad in ("random:nope", "paper:regimes", "inverted:paper:x", "bogus"):
        with pytest.raises(ConfigError, match="strategy"):
            plan_ranks(rep, bad, shapes=tiny)
    with pytest.raises(ConfigError, match="floor"):
        plan_ranks(rho, "calibrated", shapes=tiny)  # no report, no floor: the calibrated rule cannot be made

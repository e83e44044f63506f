"""CKA-guided LoRA rank allocation: per-block similarity -> `RankPlan` -> PEFT `rank_pattern` / `alpha_pattern`.

Direction: LOW similarity (a block whose representation shifted most) gets a HIGH rank. Strategies
(docs/design.md, "Rank allocation"):
- paper: the paper's rule verbatim on the raw rho of each block: rho < t0 -> ranks[0], t0 <= rho < t1 -> ranks[1],
  else ranks[2] (16 / 8 / 4 at 0.5 / 0.7). No fallback: a plan that is not contiguous, or uniform because every block
  lies in one regime, is what the rule says.
- calibrated: the paper's rank for every block shifted beyond the same-domain floor, the least rank (ranks[2]) for
  every other block. The floor can only lower a rank, never raise one; with no block shifted the plan is uniform at
  the least rank.
- regimes (round one's rule, kept under its name so its committed results stay reproducible): three regimes from thresholds on rho (rho < t0 -> ranks[0], t0 <= rho < t1 -> ranks[1], else ranks[2]);
  when the thresholds put every block in one regime, the best contiguous 3-segment (least squares) fit of rho;
  when that fit is degenerate (constant rho, < 3 blocks), the paper's split 1-10 / 11-22 / 23-32 scaled to depth.
- proportional (Theorem 1): r ∝ (1 − rho), scaled to the parameter budget, rounded to powers of two.
- uniform, inverted (a rule's plan mirrored over depth: same ranks, same budget), random (a rule's ranks permuted,
  seeded) for ablations; the rule they permute is `base` (default regimes; the strategy string "inverted:paper" or
  "random:paper:2" names base and seed, see `parse_strategy`).
Calibration (regimes and proportional): given a report with the same-domain floor, regimes and proportional give extra rank only to the
blocks whose shift beyond the floor is real (`LayerSimilarity.shifted`); every other block gets the least-shifted
rank (regimes: the shifted blocks split into the two upper regimes by the same rule, applied among them) or r = 1
(proportional, r ∝ the shift beyond the floor). With no shifted block the plan is uniform
and says "no measurable shift above the floor"; inverted and random permute that plan's ranks.
Parameter counts come from module shapes: LoRA on Linear(in, out) with rank r costs r·(in + out).
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from backend.analysis.report import LayerSimilarityReport
from backend.atomic import atomic_write_json
from backend.errors import ConfigError

__all__ = ["TARGETS", "STRATEGIES", "RULES", "parse_strategy", "PAPER_SPLIT", "LayerShapes", "layer_shapes", "lora_params", "paper_split",
           "contiguous_fit", "regime_labels", "paper_labels", "RankPlan", "plan_ranks"]

TARGETS = ("attn.qkv", "attn.proj")  # the encoder's attention projections (docs/design.md, Adapters)
STRATEGIES = ("paper", "calibrated", "regimes", "proportional", "uniform", "inverted", "random")
RULES = ("paper", "calibrated", "regimes")  # the rules a plan is made by; inverted / random permute one of them
PAPER_SPLIT = (10, 22, 32)  # ViT-H blocks 1-10 / 11-22 / 23-32
LayerShapes = dict[int, dict[str, tuple[int, int]]]  # layer -> target -> (in_features, out_features)


def layer_shapes(source: Any) -> LayerShapes:
    """(in, out) of `attn.qkv` and `attn.proj` per block, from a SamModel (or wrapper) or a shapes dict."""
    if isinstance(source, Mapping):
        out: LayerShapes = {}
        for layer, targets in source.items():
            if set(targets) != set(TARGETS):
                raise ConfigError(f"shapes of layer {layer} must give exactly {TARGETS}, got {sorted(targets)}")
            out[int(layer)] = {t: (int(targets[t][0]), int(targets[t][1])) for t in TARGETS}
        return dict(sorted(out.items()))
    from backend.analysis.layer_shift import find_vision_encoder

    from backend.models.targets import encoder_blocks

    enc = find_vision_encoder(source)
    shapes: LayerShapes = {}
    for i, block in enumerate(encoder_blocks(enc)):  # SAM's ViT layers or SAM 2's Hiera blocks
        shapes[i] = {}
        for t in TARGETS:
            mod = block.get_submodule(t)
            mod = getattr(mod, "base_layer", mod)  # a PEFT-wrapped Linear
            shapes[i][t] = (int(mod.in_features), int(mod.out_features))
    return shapes


def _shapes_from_name(model: str) -> LayerShapes:
    from backend.models.registry import model_spec

    spec = model_spec(model.removeprefix("random:"))
    if spec.sam2 is not None:  # Hiera: widths change by stage
        from backend.models.targets import hiera_target_shapes

        return hiera_target_shapes(spec.sam2)
    if spec.tinyvit is not None:  # TinyViT's attention blocks: each stage's width in and out (the merge widened it)
        return {i: {"attn.qkv": (w, 3 * w), "attn.proj": (w, w)}
                for i, (w, _, _) in enumerate(spec.tinyvit.block_shapes())}
    h = spec.hidden
    return {i: {"attn.qkv": (h, 3 * h), "attn.proj": (h, h)} for i in range(spec.blocks)}


def lora_params(shapes: LayerShapes, ranks: Mapping[int, int]) -> dict[int, int]:
    """Trainable LoRA parameters per layer: Σ over targets of r·(in + out)."""
    return {layer: int(ranks[layer]) * sum(i + o for i, o in shapes[layer].values()) for layer in shapes}


def paper_split(n_layers: int) -> tuple[int, int]:
    """Cut points (a, b) of the paper's 10/22/32 split scaled to `n_layers`: regimes [0,a), [a,b), [b,L)."""
    if n_layers < 3:
        raise ConfigError(f"three regimes need at least 3 layers, got {n_layers}")
    a = min(max(1, int(n_layers * PAPER_SPLIT[0] / PAPER_SPLIT[2] + 0.5)), n_layers - 2)
    b = min(max(a + 1, int(n_layers * PAPER_SPLIT[1] / PAPER_SPLIT[2] + 0.5)), n_layers - 1)
    return a, b


def contiguous_fit(values: Sequence[float], *, tol: float = 1e-12) -> tuple[int, int] | None:
    """Best least-squares piecewise-constant fit of `values` [L] with 3 contiguous segments: cuts (a, b).

    Returns None when the fit is degenerate (fewer than 3 values, or the values are constant within `tol`).
    """
    v = np.asarray(values, dtype=np.float64)
    n = len(v)
    if n < 3 or float(np.var(v)) <= tol:
        return None
    c1, c2 = np.concatenate([[0.0], np.cumsum(v)]), np.concatenate([[0.0], np.cumsum(v * v)])

    def sse(i: int, j: int) -> float:
        s, m = c1[j] - c1[i], j - i
        return c2[j] - c2[i] - s * s / m

    best = min(((sse(0, a) + sse(a, b) + sse(b, n), a, b) for a in range(1, n - 1) for b in range(a + 1, n)))
    return best[1], best[2]


def regime_labels(values: Sequence[float], *, thresholds: tuple[float, float] = (0.5, 0.7)) -> tuple[list[int], str]:
    """Regime per layer (0 = most shifted, 2 = least shifted) and how it was found."""
    v = np.asarray(values, dtype=np.float64)
    lo, hi = thresholds
    labels = [0 if x < lo else (1 if x < hi else 2) for x in v]
    if len(set(labels)) > 1:
        runs = 1 + sum(a != b for a, b in zip(labels, labels[1:]))
        return labels, f"thresholds {lo}/{hi}" + ("" if runs <= 3 else f" (not contiguous: {runs} runs)")
    cuts = contiguous_fit(v)
    if cuts is None:
        a, b = paper_split(len(v))
        return [0 if i < a else (1 if i < b else 2) for i in range(len(v))], \
            f"paper split 10/22/32 scaled to {len(v)} blocks (thresholds and 3-segment fit degenerate)"
    a, b = cuts
    segments = [(0, a), (a, b), (b, len(v))]
    order = np.argsort([v[s:e].mean() for s, e in segments], kind="stable")  # lowest mean -> regime 0
    rank_of_segment = {int(seg): r for r, seg in enumerate(order)}
    labels = [rank_of_segment[0 if i < a else (1 if i < b else 2)] for i in range(len(v))]
    return labels, f"3-segment fit (blocks [0,{a}) [{a},{b}) [{b},{len(v)})), thresholds {lo}/{hi} split nothing"


@dataclass(frozen=True)
class RankPlan:
    """LoRA ranks per encoder block with their exact trainable-parameter count.

    Args:
        ranks: layer (0-based block) -> rank, same for `attn.qkv` and `attn.proj`.
        strategy: one of STRATEGIES; method: how the ranks were derived, in words.
        trainable_params: Σ per_layer_params; per_layer_params: layer -> r·Σ(in + out) over the targets.
        budget: the parameter budget the plan was made against (default: uniform r = 8 on the same targets).
        shapes: layer -> target -> (in, out) used for the counts.
        similarity: layer -> rho the plan came from (None for uniform without a report); definition: its measure.
        alpha_ratio: lora_alpha = alpha_ratio · r for every layer (keeps the LoRA scaling fixed).
        seed: the seed of the random strategy.
    """

    ranks: dict[int, int]
    strategy: str
    trainable_params: int
    per_layer_params: dict[int, int]
    budget: int
    shapes: LayerShapes
    method: str = ""
    similarity: dict[int, float] | None = None
    definition: str | None = None
    alpha_ratio: float = 2.0
    seed: int | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.strategy not in STRATEGIES:
            raise ConfigError(f"RankPlan.strategy must be one of {STRATEGIES}, got {self.strategy!r}")
        if set(self.ranks) != set(self.shapes):
            raise ConfigError("RankPlan.ranks and RankPlan.shapes must cover the same layers")
        if any(int(r) < 1 for r in self.ranks.values()):
            raise ConfigError(f"RankPlan.ranks must all be >= 1, got {self.ranks}")
        if lora_params(self.shapes, self.ranks) != self.per_layer_params or \
                sum(self.per_layer_params.values()) != self.trainable_params:
            raise ConfigError("RankPlan.per_layer_params / trainable_params do not match ranks and shapes")

    @property
    def alphas(self) -> dict[int, float]:
        """layer -> lora_alpha."""
        return {k: self.alpha_ratio * r for k, r in self.ranks.items()}

    @staticmethod
    def module_pattern(layer: int) -> str:
        """The PEFT pattern key of one block's targets (matched as `(.*\\.)?(key)$` against module names)."""
        return rf"vision_encoder\.(?:layers|backbone\.blocks)\.{int(layer)}\.attn\.(qkv|proj)"

    def to_peft(self) -> dict[str, Any]:
        """Keyword arguments for `peft.LoraConfig`: target_modules (a full-match regex), r, lora_alpha,
        rank_pattern and alpha_pattern (one entry per block, alpha = alpha_ratio · r)."""
        default = Counter(self.ranks.values()).most_common(1)[0][0]
        return {
            "target_modules": r"(.*\.)?vision_encoder\.(?:layers|backbone\.blocks)\.\d+\.attn\.(qkv|proj)",
            "r": int(default),
            "lora_alpha": self.alpha_ratio * default,
            "rank_pattern": {self.module_pattern(k): int(r) for k, r in self.ranks.items()},
            "alpha_pattern": {self.module_pattern(k): a for k, a in self.alphas.items()},
        }

    def to_dict(self) -> dict[str, Any]:
        return {"ranks": {str(k): v for k, v in self.ranks.items()}, "strategy": self.strategy,
                "trainable_params": self.trainable_params,
                "per_layer_params": {str(k): v for k, v in self.per_layer_params.items()}, "budget": self.budget,
                "shapes": {str(k): {t: list(s) for t, s in v.items()} for k, v in self.shapes.items()},
                "method": self.method,
                "similarity": None if self.similarity is None else {str(k): v for k, v in self.similarity.items()},
                "definition": self.definition, "alpha_ratio": self.alpha_ratio, "seed": self.seed, "meta": self.meta}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "RankPlan":
        try:
            return cls(ranks={int(k): int(v) for k, v in d["ranks"].items()}, strategy=d["strategy"],
                       trainable_params=int(d["trainable_params"]),
                       per_layer_params={int(k): int(v) for k, v in d["per_layer_params"].items()},
                       budget=int(d["budget"]), shapes=layer_shapes(d["shapes"]), method=d.get("method", ""),
                       similarity=None if d.get("similarity") is None else
                       {int(k): float(v) for k, v in d["similarity"].items()},
                       definition=d.get("definition"), alpha_ratio=float(d.get("alpha_ratio", 2.0)),
                       seed=d.get("seed"), meta=dict(d.get("meta", {})))
        except (KeyError, TypeError, AttributeError) as e:
            raise ConfigError(f"not a RankPlan dict ({e!r}); save plans with RankPlan.save") from e

    def save(self, path: str | Path) -> Path:
        """Write as JSON atomically; returns the path."""
        path = Path(path)
        atomic_write_json(path, self.to_dict())
        return path

    @classmethod
    def load(cls, path: str | Path) -> "RankPlan":
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"rank plan {path} does not exist: make one with plan_ranks(...).save(path)")
        try:
            return cls.from_dict(json.loads(path.read_text()))
        except json.JSONDecodeError as e:
            raise ConfigError(f"rank plan {path} is not valid JSON ({e})") from e


def _similarity(report: Any) -> tuple[dict[int, float] | None, str | None, str | None]:
    if report is None:
        return None, None, None
    if isinstance(report, LayerSimilarityReport):
        return report.similarity(), report.definition, report.model
    if isinstance(report, Mapping):
        return {int(k): float(v) for k, v in report.items()}, None, None
    return {i: float(v) for i, v in enumerate(report)}, None, None


def _floor(report: Any, respect_floor: bool) -> tuple[set[int] | None, dict[str, Any]]:
    """The shifted blocks of a report with a floor (None without one), and what the plan records of it."""
    if not respect_floor or not isinstance(report, LayerSimilarityReport) or not report.has_floor:
        return None, {}
    if any(ls.shifted is None for ls in report.layers):
        raise ConfigError("the report has a floor but its shift test could not be made (it needs >= 2 seeds, 5 "
                          "recommended): re-run the analysis with more seeds, or plan with respect_floor=False")
    shifted = set(report.shifted_layers())
    return shifted, {"floor": {ls.layer: ls.floor for ls in report.layers}, "shifted": sorted(shifted),
                     "shift": {ls.layer: ls.shift for ls in report.layers}, "floor_test": report.floor_test}


def _proportional(w: dict[int, float], cost: dict[int, int], budget: int, max_rank: dict[int, int]):
    total_w = sum(cost[k] * w[k] for k in w)
    if total_w <= 0:
        return None
    target = {k: budget * w[k] / total_w for k in w}  # continuous optimum, Σ cost·r = budget
    ranks = {k: int(min(max_rank[k], 2 ** round(math.log2(t)) if t >= 1 else 1)) for k, t in target.items()}
    ratio = lambda k: ranks[k] / target[k] if target[k] > 0 else math.inf  # noqa: E731
    spent = lambda: sum(cost[k] * ranks[k] for k in ranks)  # noqa: E731
    while spent() > budget and any(r > 1 for r in ranks.values()):
        k = max((k for k in ranks if ranks[k] > 1), key=ratio)
        ranks[k] //= 2
    while True:
        room = [k for k in ranks if ranks[k] * 2 <= max_rank[k] and spent() + cost[k] * ranks[k] <= budget]
        if not room:
            return ranks
        k = min(room, key=ratio)
        ranks[k] *= 2


def parse_strategy(spec: str) -> tuple[str, str, int]:
    """A strategy string -> (strategy, base rule, seed).

    "paper" -> ("paper", "paper", 0); "inverted:paper" -> ("inverted", "paper", 0); "random:paper:2" ->
    ("random", "paper", 2); a bare "inverted" / "random" permutes "regimes" (round one's rule).

    Raises: ConfigError naming what is wrong.
    """
    parts = str(spec).split(":")
    strategy = parts[0]
    if strategy not in STRATEGIES or len(parts) > 3 or (len(parts) > 1 and strategy not in ("inverted", "random")):
        raise ConfigError(f"strategy must be one of {STRATEGIES}, or 'inverted:<rule>' / 'random:<rule>:<seed>' with "
                          f"a rule of {RULES}; got {spec!r}")
    base = parts[1] if len(parts) > 1 else ("regimes" if strategy in ("inverted", "random", "proportional",
                                                                        "uniform") else strategy)
    if base not in RULES:
        raise ConfigError(f"strategy {spec!r}: the rule it permutes must be one of {RULES}, got {base!r}")
    try:
        seed = int(parts[2]) if len(parts) > 2 else 0
    except ValueError as e:
        raise ConfigError(f"strategy {spec!r}: the permutation seed must be an integer") from e
    return strategy, base, seed


def paper_labels(values: Sequence[float], *, thresholds: tuple[float, float] = (0.5, 0.7)) -> tuple[list[int], str]:
    """The paper's regime per block from raw rho, verbatim (0: rho < t0, 1: t0 <= rho < t1, 2: rho >= t1), and how
    the plan reads (the number of contiguous runs; one regime everywhere is a uniform plan, as the rule says)."""
    lo, hi = thresholds
    labels = [0 if x < lo else (1 if x < hi else 2) for x in np.asarray(values, dtype=np.float64)]
    runs = 1 + sum(a != b for a, b in zip(labels, labels[1:]))
    how = f"the paper's thresholds {lo}/{hi} on raw rho"
    if len(set(labels)) == 1:
        how += " (every block in one regime: uniform, as the rule says)"
    elif runs > 3:
        how += f" (not contiguous: {runs} runs, as the rule says)"
    return labels, how


def plan_ranks(report: LayerSimilarityReport | Mapping[int, float] | Sequence[float] | None, strategy: str, *,
               budget: int | None = None, ranks: tuple[int, int, int] = (16, 8, 4),
               thresholds: tuple[float, float] = (0.5, 0.7), shapes: Any = None, seed: int = 0,
               uniform_rank: int = 8, alpha_ratio: float = 2.0, respect_floor: bool = True) -> RankPlan:
    """Turn per-block similarity into LoRA ranks.

    Args:
        report: a `LayerSimilarityReport`, or layer -> rho, or rho per layer [L] (None only for "uniform").
        strategy: "paper" | "calibrated" | "regimes" | "proportional" | "uniform" | "inverted" | "random", or
            "inverted:<rule>" / "random:<rule>:<seed>" (`parse_strategy`; `seed` is then the string's).
        budget: trainable-parameter budget (default: uniform `uniform_rank` on the same targets); proportional and
            uniform are scaled to it, the regime-based plans report it beside their own count.
        ranks: ranks of the (most shifted, middle, least shifted) regimes.
        thresholds: rho thresholds (t0, t1) between the regimes, t0 < t1.
        shapes: a SamModel (or wrapper) or layer -> {"attn.qkv": (in, out), "attn.proj": (in, out)}; default: from
            the report's registry model name.
        seed: the permutation seed of "random"; uniform_rank: the rank of the default budget.
        alpha_ratio: lora_alpha / r for every layer.
        respect_floor: with a report that carries the same-domain floor, give extra rank only to the blocks
            shifted beyond it (a uniform plan when none is); False plans from the raw rho.
    """
    spec = strategy
    strategy, rule, spec_seed = parse_strategy(spec)
    if ":" in spec:
        seed = spec_seed
    if len(ranks) != 3 or any(int(r) < 1 for r in ranks):
        raise ConfigError(f"ranks must be three positive ranks (most shifted, middle, least shifted), got {ranks}")
    if len(thresholds) != 2 or not thresholds[0] < thresholds[1]:
        raise ConfigError(f"thresholds must be (t0, t1) with t0 < t1, got {thresholds}")
    sim, definition_, model_name = _similarity(report)
    if shapes is None:
        if model_name is None:
            raise ConfigError("pass shapes= (a SamModel or layer -> (in, out) shapes) when the report has no model")
        layer_shape = _shapes_from_name(model_name)
    else:
        layer_shape = layer_shapes(shapes)
    if sim is not None:
        if set(sim) != set(layer_shape):
            raise ConfigError(f"the similarity covers layers {sorted(sim)} but the model has {sorted(layer_shape)}")
        if any(not math.isfinite(v) for v in sim.values()):
            raise ConfigError("the similarity has nan/inf layers; re-run the analysis with more images or tokens")
    elif strategy != "uniform":
        raise ConfigError(f"strategy {strategy!r} needs a similarity report")
    cost = {k: sum(i + o for i, o in v.values()) for k, v in layer_shape.items()}
    default_budget = uniform_rank * sum(cost.values())
    budget = default_budget if budget is None else int(budget)
    if budget < sum(cost.values()):
        raise ConfigError(f"budget {budget} is below rank 1 on every layer ({sum(cost.values())} parameters)")
    layers = sorted(layer_shape)
    shifted, meta = _floor(report, respect_floor)
    if rule == "calibrated" and shifted is None:
        raise ConfigError("the calibrated rule needs a report with the same-domain floor and its shift test "
                          "(analyse with floor=True and >= 2 seeds), and respect_floor=True")
    meta["rule"] = rule
    method = ""
    if strategy == "uniform" or (shifted == set() and rule == "regimes"):
        r = budget // sum(cost.values())
        chosen = {k: r for k in layers}
        method = f"uniform r={r}" if strategy == "uniform" else \
            f"no measurable shift above the floor: uniform r={r} (asked for {strategy})"
    elif strategy == "proportional":
        max_rank = {k: min(min(s) for s in layer_shape[k].values()) for k in layers}
        w = {k: max(0.0, 1.0 - v) for k, v in sim.items()} if shifted is None else \
            {k: max(0.0, meta["shift"][k]) if k in shifted else 0.0 for k in layers}
        got = _proportional(w, cost, budget, max_rank)
        if got is None:
            r = budget // sum(cost.values())
            chosen, method = {k: r for k in layers}, f"r ∝ (1 − rho) is 0 everywhere: uniform r={r}"
        else:
            chosen, method = got, "r ∝ (1 − rho), scaled to the budget, powers of two" if shifted is None else \
                "r ∝ the shift beyond the floor ((1 − rho) − (1 − rho_floor)) on the shifted blocks, r = 1 elsewhere, " \
                "scaled to the budget, powers of two"
    else:
        values = [sim[k] for k in layers]
        if rule == "paper":  # raw rho, the floor not consulted (it is still recorded in meta)
            labels, method = paper_labels(values, thresholds=thresholds)
        elif rule == "calibrated":  # the paper's rank where shifted beyond the floor, the least rank elsewhere
            paper, how = paper_labels(values, thresholds=thresholds)
            labels = [lab if k in shifted else 2 for k, lab in zip(layers, paper)]
            kept = [k for k in layers if k in shifted]
            method = (f"calibrated: {how} on the {len(kept)} blocks shifted beyond the floor {kept}, r={ranks[2]} on "
                      "the others" if kept else
                      f"calibrated: no measurable shift above the floor: uniform r={ranks[2]} (the least rank)")
        elif shifted is None:
            labels, method = regime_labels(values, thresholds=thresholds)
        else:  # shifted blocks share the two upper regimes, every other block gets the least rank
            moved = [k for k in layers if k in shifted]
            if len(moved) <= 2:
                up, how = [0] * len(moved), "all of them in the most-shifted regime"
            else:
                up, how = regime_labels([sim[k] for k in moved], thresholds=thresholds)
                up, how = [min(lab, 1) for lab in up], how + " among them, the upper two regimes"
            regime_of = dict(zip(moved, up))
            labels = [regime_of.get(k, 2) for k in layers]
            method = (f"extra rank only on the {len(moved)} blocks shifted beyond the floor {moved} ({how}); "
                      f"the others r={ranks[2]}")
        chosen = {k: int(ranks[lab]) for k, lab in zip(layers, labels)}
        meta["regimes"] = labels
        if strategy == "inverted":
            # Mirror the plan over depth (block i gets the rank of block L-1-i): the most shifted blocks get the
            # least rank and the same multiset of ranks is used, so the budget is the regimes plan's whenever the
            # blocks have equal shapes (reversing the three regime ranks instead changes the budget when the
            # regimes have unequal lengths). For the paper's monotone 3-regime pattern both are the same.
            before = [chosen[k] for k in layers]
            chosen = {k: before[len(layers) - 1 - i] for i, k in enumerate(layers)}
            method = "inverted (mirrored over depth) of " + method
        if strategy == "random":
            perm = np.random.default_rng(seed).permutation(len(layers))
            pool = [chosen[k] for k in layers]
            chosen = {k: int(pool[j]) for k, j in zip(layers, perm)}
            method = f"random permutation (seed {seed}) of the {rule} ranks; " + method
    meta["spec"] = spec
    per_layer = lora_params(layer_shape, chosen)
    return RankPlan(ranks=chosen, strategy=strategy, trainable_params=sum(per_layer.values()),
                    per_layer_params=per_layer, budget=budget, shapes=layer_shape, method=method, similarity=sim,
                    definition=definition_, alpha_ratio=alpha_ratio, seed=seed if strategy == "random" else None,
                    meta=meta)

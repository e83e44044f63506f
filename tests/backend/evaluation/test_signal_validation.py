"""The signals' rho on a planted case with a known answer, the leave-one-domain-out combination, and the ship rule."""

from __future__ import annotations

import json

import numpy as np
import pytest

from backend.errors import ConfigError
from backend.evaluation.failure_ranking import default_ranking, rank_confidence, ranking_choices
from backend.evaluation.signal_combo import Combination, fit_combination, leave_one_domain_out
from backend.evaluation.signal_validation import validate
from backend.evaluation.signals import (confidence, depth_boundary_agreement, depth_spread, mask_iou,
                                        precision_at_worst, spearman_rho)


def _planted(n: int = 16):
    """Objects standing in front of a sloped table (depth grows 2 cm per pixel column), and a predictor whose mask
    leaks `e` px past each object onto the table, with a planted error e that differs per object (10, 14, ..
    70 px in a random order: more than the object's own width): IoU falls with e, and so must both depth signals."""
    rows = []
    rng = np.random.default_rng(0)
    errors = 10 + 4 * rng.permutation(n)
    xs = np.arange(96)[None, :].repeat(64, 0)
    depth = (1.0 + 0.02 * xs).astype(np.float32)
    for e in errors:
        gt = np.zeros((64, 96), bool)
        gt[20:44, 16:24] = True
        d = np.where(gt, 0.6, depth)
        pred = gt.copy()
        pred[20:44, 24:24 + int(e)] = True  # leaks e px to the right onto the table
        rows.append({"iou": mask_iou(pred, gt), "depth_boundary": depth_boundary_agreement(pred, d),
                     "depth_spread": depth_spread(pred, d)})
    return rows, errors


def test_depth_signals_rank_a_planted_error():
    rows, errors = _planted()
    iou = np.array([r["iou"] for r in rows])
    assert spearman_rho(-errors.astype(float), iou) == pytest.approx(1.0)  # the planted order is the IoU order
    for s in ("depth_boundary", "depth_spread"):
        conf = confidence(s, [r[s] for r in rows])
        assert spearman_rho(conf, iou) > 0.9, s
        assert precision_at_worst(conf, iou) == 1.0, s
    # what the median absolute deviation cannot see: a leak onto a flat wall under half the mask's pixels
    gt = np.zeros((64, 96), bool)
    gt[20:44, 16:40] = True
    pred = gt.copy()
    pred[20:44, 40:50] = True
    assert depth_spread(pred, np.where(gt, 0.6, 1.4)) == 0.0


def _domains(rng, names=("a", "b", "c"), n=60, informative="depth_boundary"):
    """Rows where `informative` tracks IoU closely and predicted IoU is noisy."""
    rows = []
    for d in names:
        iou = rng.uniform(0, 1, n)
        for y in iou:
            r = {"domain": d, "model": "m", "iou": float(y), "predicted_iou": float(y + rng.normal(0, 0.6)),
                 "stability": float(rng.uniform()), "jitter": float(rng.uniform()),
                 "depth_boundary": float(rng.uniform()), "depth_spread": float(rng.uniform()), "disagreement": None}
            r[informative] = float(y + rng.normal(0, 0.05))
            rows.append(r)
    return rows


def test_leave_one_domain_out_never_reads_the_held_out_labels():
    rng = np.random.default_rng(1)
    rows = _domains(rng)
    x = np.array([[r[f] for f in ("predicted_iou", "stability", "jitter", "depth_boundary", "depth_spread")]
                  for r in rows])
    iou = np.array([r["iou"] for r in rows])
    dom = [r["domain"] for r in rows]
    first = leave_one_domain_out(x, iou, dom)
    assert {d: c.trained_on for d, (c, _) in first.items()} == {"a": ("b", "c"), "b": ("a", "c"), "c": ("a", "b")}
    scrambled = iou.copy()
    held = np.array(dom) == "c"
    scrambled[held] = rng.uniform(0, 1, held.sum())  # any labels at all on the held-out domain
    second = leave_one_domain_out(x, scrambled, dom)
    np.testing.assert_array_equal(first["c"][1], second["c"][1])  # its scores cannot depend on its labels
    assert not np.array_equal(first["a"][1], second["a"][1])  # while a's fit did read c's labels


def test_combination_ships_only_when_it_beats_predicted_iou_on_most_domains():
    rng = np.random.default_rng(2)
    res = validate(_domains(rng), n_boot=20)
    assert res["ship_combination"] and res["wins"] >= 2 and res["n_domains"] == 3
    for d, e in res["domains"].items():
        assert d not in e["combined_trained_on"]
        assert e["signals"]["combined"]["rho"] > 0.8
    # predicted IoU itself perfect: nothing can beat it, so the combination does not ship
    rows = _domains(rng, informative="predicted_iou")
    for r in rows:
        r["predicted_iou"] = r["iou"]
    res2 = validate(rows, n_boot=20)
    assert not res2["ship_combination"]


def test_combination_round_trips_and_validates():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(80, 2))
    y = (x[:, 0] > 0).astype(int)
    c = fit_combination(x, y, features=("a", "b"), trained_on=("d1",))
    assert Combination.from_dict(json.loads(json.dumps(c.to_dict()))) == c
    p = c.p_wrong(np.array([[2.0, 0.0], [-2.0, 0.0], [np.nan, 0.0]]))
    assert p[0] > 0.9 > 0.1 > p[1] and 0.1 < p[2] < 0.9  # NaN imputed at the training mean
    with pytest.raises(ConfigError):
        fit_combination(x, np.zeros(80), features=("a", "b"))
    with pytest.raises(ConfigError):
        Combination(("a",), (0.0,), (0.0,), (1.0,), 0.0)


def test_ranking_file_decides_the_default(tmp_path):
    rows = [{"predicted_iou": 0.9, "depth_spread": 0.01}, {"predicted_iou": 0.2, "depth_spread": None}]
    missing = tmp_path / "none.json"
    assert default_ranking(missing) == "predicted_iou" and "combined" not in ranking_choices(missing)
    np.testing.assert_array_equal(rank_confidence(rows, "predicted_iou", path=missing), [0.9, 0.2])
    with pytest.raises(ConfigError, match="did not ship"):
        rank_confidence(rows, "combined", path=missing)
    combo = Combination(("predicted_iou",), (0.5,), (0.2,), (-3.0,), 0.0)
    shipped = tmp_path / "ranking.json"
    shipped.write_text(json.dumps({"ranking": "combined", "combination": combo.to_dict()}))
    assert ranking_choices(shipped)[0] == "combined"
    conf = rank_confidence(rows, "combined", path=shipped)
    assert conf[0] > conf[1]
    assert np.isnan(rank_confidence(rows, "depth_spread", path=shipped)[1])

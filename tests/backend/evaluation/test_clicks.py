"""The RITM click simulator on hand-made masks (each click lands where the protocol says), NoC of a perfect and a
hopeless predictor, and the effort summaries and paired test over objects."""

import numpy as np
import pytest
from scipy.stats import wilcoxon

from backend.errors import PromptError
from backend.evaluation.clicks import Click, click_sequence, effort_stats, next_click, noc
from backend.evaluation.effort import costliest, effort_summary, paired_clicks
from backend.models.prediction import MaskPrediction
from backend.models.prompt import farthest_interior_point


def rect(h, w, y0, y1, x0, x1):
    m = np.zeros((h, w), bool)
    m[y0:y1, x0:x1] = True
    return m


def test_first_click_is_the_farthest_interior_point():
    gt = rect(40, 60, 10, 21, 20, 31)  # an 11 x 11 square: its centre is the one deepest pixel
    assert next_click(np.zeros_like(gt), gt) == Click(25, 15, True)
    wide = rect(40, 60, 10, 21, 20, 51)  # 11 x 31: row 15 is deepest from x = 25 to 45; row-major picks x = 25
    assert next_click(np.zeros_like(wide), wide) == Click(25, 15, True)
    assert list(farthest_interior_point(wide)) == [25, 15]  # the evaluator's single point prompt


def test_the_deeper_error_region_wins_and_sets_the_label():
    gt = rect(60, 60, 5, 45, 5, 45)
    pred = gt.copy()
    pred[10:30, 10:30] = False  # a 20 x 20 miss inside the object: depth 10
    pred[50:54, 50:54] = True  # a 4 x 4 false alarm: depth 2 (area would not decide it either way)
    c = next_click(pred, gt)
    assert c.positive and 19 <= c.x <= 20 and 19 <= c.y <= 20
    pred2 = gt.copy()
    pred2[46:60, 0:60] = True  # a 14-px-deep false alarm band along the bottom, reaching the image border
    pred2[20:24, 20:24] = False  # a 4 x 4 miss
    c2 = next_click(pred2, gt)
    assert not c2.positive and c2.y >= 46  # in the false alarm, where its distance to its boundary is largest
    fp = pred2 & ~gt
    from scipy import ndimage
    dt = ndimage.distance_transform_edt(np.pad(fp, 1))[1:-1, 1:-1]
    assert dt[c2.y, c2.x] == dt.max()


def test_a_tie_goes_to_the_negative_click_and_clicked_pixels_are_skipped():
    gt = rect(30, 60, 0, 30, 0, 30)
    pred = rect(30, 60, 0, 30, 30, 60)  # the miss and the false alarm are mirror images: equal depth
    c = next_click(pred, gt)
    assert not c.positive and c.x >= 30
    clicked = np.zeros_like(gt)
    clicked[c.y, c.x] = True
    c2 = next_click(pred, gt, clicked=clicked)
    assert (c2.x, c2.y) != (c.x, c.y)
    assert next_click(gt, gt) is None  # nothing left to correct
    with pytest.raises(PromptError, match="empty"):
        next_click(gt, np.zeros_like(gt))
    with pytest.raises(PromptError, match="shape"):
        next_click(gt[:, :10], gt)


class OraclePredictor:
    """A stand-in annotator target: each positive click reveals a disk of the object, each negative click removes a
    disk (radius `r` px), so the clicks needed are known. `r = None` never reveals anything (a hopeless model)."""

    def __init__(self, gt, r, perfect=False):
        self.gt, self.r, self.perfect, self.calls = gt, r, perfect, []
        yy, xx = np.mgrid[: gt.shape[0], : gt.shape[1]]
        self.yy, self.xx = yy, xx

    def predict(self, prompt, *, multimask=True):
        self.calls.append((prompt.points.copy(), prompt.labels.copy(), prompt.mask_input is not None, multimask))
        if self.perfect:
            m = self.gt.copy()
        elif self.r is None:
            m = np.zeros_like(self.gt)
        else:
            m = np.zeros_like(self.gt)
            for (x, y), lab in zip(prompt.points, prompt.labels):
                disk = (self.xx - x) ** 2 + (self.yy - y) ** 2 <= self.r ** 2
                m = (m | (disk & self.gt)) if lab == 1 else (m & ~disk)
        k = 3 if multimask else 1
        return MaskPrediction(masks=np.repeat(m[None], k, 0), scores=np.linspace(0.9, 0.5, k).astype(np.float32),
                              low_res_logits=np.zeros((k, 8, 8), np.float32), timings={})


def test_noc_of_a_perfect_and_a_hopeless_predictor():
    gt = rect(48, 48, 8, 40, 8, 40)
    perfect = click_sequence(OraclePredictor(gt, 0, perfect=True), gt, max_clicks=20)
    assert perfect["ious"] == [1.0] * 20 and len(perfect["clicks"]) == 1  # no error left: no second click
    assert noc(perfect["ious"], 0.9) == (1, True)
    hopeless = OraclePredictor(gt, None)
    seq = click_sequence(hopeless, gt, max_clicks=20)
    assert seq["ious"] == [0.0] * 20 and noc(seq["ious"], 0.85) == (20, False)
    assert len({tuple(c[:2]) for c in seq["clicks"]}) == 20  # never the same pixel twice
    # the protocol's prompt: click 1 multimask without mask_input, later clicks single-mask with the logits
    assert hopeless.calls[0][2:] == (False, True) and all(c[2:] == (True, False) for c in hopeless.calls[1:])
    assert [len(c[0]) for c in hopeless.calls] == list(range(1, 21))
    st = effort_stats([perfect["ious"], seq["ious"]], max_clicks=20)
    assert (st["noc85"], st["noc90"], st["fail90"], st["fail85"]) == (10.5, 10.5, 1, 1)
    assert st["miou_at"] == [0.5] * 20


def test_a_growing_oracle_reaches_the_threshold_after_the_clicks_it_needs():
    gt = rect(64, 64, 0, 64, 0, 64)  # the whole image; each click reveals a disk of radius 20
    seq = click_sequence(OraclePredictor(gt, 20), gt, max_clicks=20)
    ious = seq["ious"]
    assert all(b >= a for a, b in zip(ious, ious[1:])) and ious[0] == pytest.approx(np.pi * 400 / 4096, abs=0.01)
    k90, ok = noc(ious, 0.9)
    assert ok and 1 < k90 < 20 and ious[k90 - 1] >= 0.9 > ious[k90 - 2]
    assert all(c[2] == 1 for c in seq["clicks"])  # it only ever misses, so every click is positive


def test_effort_summary_costliest_and_paired_clicks():
    def rec(model, i, ious, material):
        return {"dataset": "d", "frame_index": 0, "instance_id": i, "model": model, "prompt": "clicks",
                "ious": ious, "area_px": 500, "material": material}
    zs = [[0.5] * 3 + [0.95] * 2, [0.95] * 5, [0.2] * 5, [0.5, 0.91, 0.91, 0.91, 0.91]]
    ft = [[0.95] * 5, [0.95] * 5, [0.5, 0.5, 0.5, 0.9, 0.9], [0.91] * 5]
    recs = [rec("zs", i, c, "glass" if i < 2 else "opaque") for i, c in enumerate(zs)]
    recs += [rec("ft", i, c, "glass" if i < 2 else "opaque") for i, c in enumerate(ft)]
    s = effort_summary(recs, max_clicks=5)
    assert s["overall"]["zs"]["noc90"] == pytest.approx((4 + 1 + 5 + 2) / 4)
    assert s["overall"]["ft"]["fail90"] == 0 and s["overall"]["zs"]["fail90"] == 1
    assert s["by"]["material"]["zs"]["glass"]["noc90"] == pytest.approx(2.5)
    assert [r["instance_id"] for r in costliest(recs, "zs")] == [2, 0, 3, 1]
    t = paired_clicks(recs, "zs", "ft", max_clicks=5)
    d = np.array([4 - 1, 1 - 1, 5 - 4, 2 - 1], float)
    assert t["n"] == 4 and t["saved"] == pytest.approx(d.mean()) and (t["fewer"], t["more"]) == (3, 0)
    assert t["p"] == pytest.approx(wilcoxon(d, zero_method="wilcox").pvalue)
    assert paired_clicks(recs, "zs", "zs", max_clicks=5)["p"] == 1.0


def test_the_cropped_transform_is_the_full_frame_one():
    from scipy import ndimage

    from backend.evaluation.clicks import _depth
    rng = np.random.default_rng(3)
    for _ in range(5):
        region = ndimage.binary_opening(rng.random((40, 50)) > 0.4)
        region[:, :3] = rng.random((40, 3)) > 0.5  # some of it on the image border
        allowed = rng.random(region.shape) > 0.1
        full = ndimage.distance_transform_edt(np.pad(region, 1))[1:-1, 1:-1] * allowed
        assert np.array_equal(_depth(region, allowed), full)
    assert not _depth(np.zeros((4, 4), bool), np.ones((4, 4), bool)).any()


def test_click_configs_validate_and_round_trip():
    from backend.errors import ConfigError
    from backend.evaluation.config import EvaluateJobConfig, EvaluationConfig

    job = EvaluateJobConfig(prompt="clicks", max_clicks=5)
    assert EvaluateJobConfig.from_dict(job.to_dict()) == job and job.to_dict()["max_clicks"] == 5
    cfg = EvaluationConfig(models=("sam-tiny",), dataset="d", prompt="clicks", max_clicks=7)
    assert EvaluationConfig.from_dict(cfg.to_dict()) == cfg
    assert "max_clicks" not in EvaluationConfig(models=("sam-tiny",), dataset="d").to_dict()  # older configs match
    with pytest.raises(ConfigError, match="max_clicks"):
        EvaluationConfig(models=("sam-tiny",), dataset="d", prompt="clicks", max_clicks=0)

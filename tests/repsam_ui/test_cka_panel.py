"""The CKA figure: per-layer values with error bars, regime bands and ranks of a real rank plan."""

from __future__ import annotations

import numpy as np

from backend.analysis.allocation import plan_ranks
from backend.analysis.report import LayerSimilarity, LayerSimilarityReport, definition
from repsam_ui.cka_panel import cka_figure, regime_bands, report_title


def _report():
    vals = np.r_[np.linspace(0.3, 0.45, 4), np.linspace(0.55, 0.65, 4), np.linspace(0.75, 0.9, 4)]
    d = definition("domain")
    layers = tuple(LayerSimilarity(i, float(v), 0.02, 8, 512, d) for i, v in enumerate(vals))
    return LayerSimilarityReport(model="sam-tiny", source="datasets/demo/natural", target="datasets/demo/transparent",
                                 measure="domain", definition=d, layers=layers, n_images=8, tokens_per_image=None,
                                 seeds=(42,), seconds=1.0)


def test_regime_bands_group_equal_ranks():
    assert regime_bands([0, 1, 2, 3, 4], {0: 16, 1: 16, 2: 8, 3: 8, 4: 4}) == [(0, 1, 16), (2, 3, 8), (4, 4, 4)]
    assert regime_bands([0, 1], {"0": 4, "1": 4}) == [(0, 1, 4)]


def test_figure_shows_values_regimes_and_ranks():
    r = _report()
    plan = plan_ranks(r, "regimes")
    fig = cka_figure(r, plan)
    scatter = [t for t in fig.data if t.type == "scatter"][0]
    assert list(scatter.x) == list(range(12)) and np.allclose(scatter.y, [ls.value for ls in r.layers])
    assert list(scatter.error_y.array) == [0.02] * 12
    bars = [t for t in fig.data if t.type == "bar"][0]
    assert list(bars.y) == [plan.ranks[i] for i in range(12)]
    bands = regime_bands(list(range(12)), plan.ranks)
    assert len(fig.layout.shapes) == len(bands) == 3  # three regimes -> three shaded bands
    assert [b[2] for b in bands] == [16, 8, 4]
    assert report_title(r) == "sam-tiny · natural → transparent (domain)"
    assert len(cka_figure(r).layout.shapes) == 0  # without a plan: no bands

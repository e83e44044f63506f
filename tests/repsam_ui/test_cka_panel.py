"""The CKA figure: per-layer values with error bars, regime bands and ranks of a real rank plan."""

from __future__ import annotations

import numpy as np

from backend.analysis.allocation import plan_ranks
from backend.analysis.report import LayerSimilarity, LayerSimilarityReport, definition
from repsam_ui.cka_panel import cka_figure, floor_summary, regime_bands, report_title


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


def _floored(shifted_blocks):
    d = definition("domain")
    layers = tuple(LayerSimilarity(i, 0.8 if i in shifted_blocks else 0.9, 0.01, 8, 512, d, floor=0.9,
                                   floor_std=0.01, shift=0.1 if i in shifted_blocks else 0.0, shift_std=0.01,
                                   shift_p=0.001, shift_p_holm=0.01, shifted=i in shifted_blocks)
                   for i in range(12))
    return LayerSimilarityReport(model="sam-tiny", source="natural", target="datasets/demo/bin", measure="domain",
                                 definition=d, layers=layers, n_images=16, tokens_per_image=None,
                                 seeds=(42, 123), seconds=1.0, floor_test="t-test over seeds, Holm",
                                 warnings=("source and target differ in resolution",))


def test_floor_band_shifted_blocks_and_whole_rank_ticks():
    r = _floored({0, 1})
    plan = plan_ranks(r, "regimes")
    assert all(plan.ranks[i] == 4 for i in range(2, 12)) and plan.meta["shifted"] == [0, 1]
    fig = cka_figure(r, plan)
    names = [t.name for t in fig.data]
    assert "same-domain floor ± std" in names
    ring = fig.data[names.index("shifted beyond the floor")]
    assert list(ring.x) == [0, 1]
    assert list(fig.layout.yaxis2.tickvals) == sorted(set(plan.ranks.values()))
    labels = [(a.x, a.y) for a in fig.layout.annotations]
    assert len(labels) == len(set(labels)) == len(regime_bands(list(range(12)), plan.ranks))
    text = "\n".join(floor_summary(r))
    assert "blocks 0, 1" in text and "⚠ source and target differ" in text
    none = _floored(set())
    assert "No measurable shift" in "\n".join(floor_summary(none))
    assert set(plan_ranks(none, "regimes").ranks.values()) == {8}
    assert "ring" not in names and "shifted beyond the floor" not in [t.name for t in cka_figure(none).data]


def test_which_blocks_moved_is_a_paired_job_of_a_run_against_its_base(studio, connect, engine):
    _, ui = connect()
    runs = [e for e in engine.list_models() if e.run_dir is not None]
    assert runs and ui.cka.moved_model.options[0] == runs[0].name
    after = studio.events.last_seq
    ui.cka.moved_model.value = runs[0].name
    jid = ui.cka.launch_moved()
    sub = studio.events.wait("job_submitted", client_id=ui.client.client_id, after=after, timeout=30)
    cfg = engine.job(jid).config
    assert sub.data["kind"] == "cka" and cfg["measure"] == "paired" and cfg["model"] == runs[0].base
    assert cfg["other"] == str(runs[0].run_dir.resolve()) and cfg["source"].endswith(ui.state.dataset)

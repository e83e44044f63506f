"""The calibrated analysis on the SHIPPED sam-tiny: two samples of one domain are no shift; a run compared with
its own base is 1 in every block (the paired measure through the CLI)."""

import numpy as np
import pytest
import torch

from backend.analysis.__main__ import run
from backend.analysis.allocation import plan_ranks
from backend.analysis.layer_shift import analyze_layers
from backend.analysis.plot import format_table
from backend.analysis.report import LayerSimilarityReport
from backend.data.synthetic.natural import render_natural
from backend.models.loading import at_input_size_handle, load_model
from tests.fixtures.datasets import make_ocid

torch.set_num_threads(2)


def _natural(seed: int, n: int) -> list:
    rng = np.random.default_rng(seed)
    return [render_natural(rng, width=320, height=240) for _ in range(n)]


@pytest.mark.slow
def test_natural_vs_natural_is_no_shift_and_a_uniform_plan():
    model = load_model("sam-tiny")
    model = at_input_size_handle(model, 256)  # the shipped weights at the study's input: 2-4x less compute
    n, seeds = 6, (42, 123, 456)
    source, target = _natural(42, 2 * n * len(seeds)), _natural(123, n * len(seeds))  # two renderer seeds
    report = analyze_layers(model, source, target, n_images=n, seeds=seeds, batch_size=6)
    assert report.has_floor and report.config["independent_seeds"] and report.warnings == ()
    assert report.shifted_layers() == [], [(ls.layer, ls.shift, ls.shift_p_holm) for ls in report.layers]
    for strategy in ("regimes", "proportional", "inverted", "random"):
        plan = plan_ranks(report, strategy)
        assert set(plan.ranks.values()) == {8} and "no measurable shift above the floor" in plan.method
        assert plan.meta["shifted"] == [] and set(plan.meta["floor"]) == set(range(12))
    assert "no measurable shift above the floor" in format_table([report])
    # without the floor the old rule still hands out 16 / 8 / 4 to the same numbers
    assert len(set(plan_ranks(report, "regimes", respect_floor=False).ranks.values())) > 1


def test_cli_paired_measure_of_a_model_with_itself_is_one(tmp_path, capsys):
    images = tmp_path / "ocid"
    make_ocid(images)
    out = tmp_path / "out"
    rc = run(["--measure", "paired", "--model", "random:sam-tiny", "--other", "random:sam-tiny", "--source",
              str(images), "--seeds", "2", "--n-images", "2", "--out", str(out), "--no-progress"])
    assert rc == 0
    (path,) = out.glob("*paired*.json")
    rep = LayerSimilarityReport.load(path)
    assert rep.measure == "paired" and rep.tokens == "valid" and not rep.has_floor
    assert rep.values == pytest.approx(np.ones(12), abs=1e-9)
    assert run(["--measure", "paired", "--source", str(images), "--no-progress"]) == 2
    assert "--other" in capsys.readouterr().err

"""End to end: `python -m backend.analysis` on tiny datasets (an OCID-layout fixture and a PNG folder)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from backend.analysis.__main__ import run
from backend.analysis.plot import ascii_plot, format_table, save_png
from backend.analysis.report import DEFINITIONS, LayerSimilarity, LayerSimilarityReport, ReportFileError
from backend.data.imageio import write_png
from tests.fixtures.datasets import make_ocid

torch.set_num_threads(1)
REPO = Path(__file__).resolve().parents[3]


def _png_folder(root: Path, n: int, tint) -> Path:
    rng = np.random.default_rng(7)
    for i in range(n):
        write_png(root / f"{i:03d}.png", (rng.integers(0, 60, size=(36, 48, 3)) + np.array(tint)).astype(np.uint8),
                  rgb=True)
    return root


def test_cli_writes_one_report_per_target_and_a_combined_png(tmp_path, capsys):
    source = tmp_path / "ocid"
    make_ocid(source)
    t1, t2 = _png_folder(tmp_path / "blue", 4, (0, 60, 190)), _png_folder(tmp_path / "red", 4, (190, 20, 0))
    out = tmp_path / "out"
    rc = run(["--model", "random:sam-tiny", "--source", str(source), "--target", str(t1), str(t2), "--seeds", "2",
              "--n-images", "3", "--tokens-per-image", "32", "--batch-size", "2", "--out", str(out),
              "--no-progress"])
    assert rc == 0
    reports = sorted(out.glob("*.json"))
    assert [p.name for p in reports] == ["random-sam-tiny__ocid__blue.json", "random-sam-tiny__ocid__red.json"]
    rep = LayerSimilarityReport.load(reports[0])
    assert rep.model == "random:sam-tiny" and rep.is_random and rep.measure == "domain"
    assert len(rep.layers) == 12 and rep.seeds == (42, 123) and rep.tokens_per_image == 32
    assert all(0.0 <= ls.value <= 1.0 and ls.std >= 0 for ls in rep.layers)
    assert rep.values.tolist() != LayerSimilarityReport.load(reports[1]).values.tolist()
    png = out / "random-sam-tiny__ocid.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = capsys.readouterr().out
    assert DEFINITIONS["domain"] in text and "rank" in text and "trainable LoRA parameters" in text


def test_cli_errors_are_reported_not_raised(tmp_path, capsys):
    folder = _png_folder(tmp_path / "imgs", 3, (10, 10, 10))
    assert run(["--model", "random:sam-nano", "--source", str(folder), "--target", str(folder)]) == 2
    assert "unknown model" in capsys.readouterr().err
    assert run(["--model", "random:sam-tiny", "--source", str(tmp_path / "missing"), "--target", str(folder),
                "--no-progress"]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_module_entry_point_help():
    res = subprocess.run([sys.executable, "-m", "backend.analysis", "--help"], cwd=REPO, capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0 and "--target" in res.stdout


def _report(values, target="t", measure="domain"):
    d = DEFINITIONS[measure]
    layers = tuple(LayerSimilarity(i, v, 0.01, 8, 80, d, per_seed=(v,), mean_shift=0.1 if measure == "domain" else None)
                   for i, v in enumerate(values))
    return LayerSimilarityReport(model="sam-tiny", source="src", target=target, measure=measure, definition=d,
                                 layers=layers, n_images=8, tokens_per_image=None, seeds=(42,), seconds=0.5)


def test_report_json_round_trip_and_plots(tmp_path):
    rep = _report([0.1, float("nan"), 0.9])
    back = LayerSimilarityReport.load(rep.save(tmp_path / "r.json"))
    assert back.to_dict() == rep.to_dict() and np.isnan(back.values[1])
    assert json.loads((tmp_path / "r.json").read_text())["measure"] == "domain"
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ReportFileError):
        LayerSimilarityReport.load(tmp_path / "bad.json")
    with pytest.raises(ReportFileError, match="does not exist"):
        LayerSimilarityReport.load(tmp_path / "none.json")
    plot = ascii_plot([_report([0.0, 0.5, 1.0])], width=20).splitlines()
    assert [row.index("*") for row in plot[1:4]] == [5, 15, 25]  # "  i |" prefix is 5 characters
    assert "0.5000 ± 0.0100" in format_table([_report([0.0, 0.5, 1.0])])
    assert save_png([_report([0.2, 0.3, 0.4]), _report([0.5, 0.6, 0.7], "u")], tmp_path / "p.png").exists()
    with pytest.raises(Exception, match="one measure"):
        format_table([_report([0.1, 0.2, 0.3]), _report([0.1, 0.2, 0.3], measure="paired")])


def test_cli_replans_saved_reports_without_a_model(tmp_path, capsys):
    d = DEFINITIONS["domain"]
    layers = tuple(LayerSimilarity(i, 0.7, 0.01, 8, 64, d, floor=0.9, floor_std=0.01, shift=0.2, shift_std=0.01,
                                   shift_p=0.001, shift_p_holm=0.01 if i < 3 else 1.0, shifted=i < 3)
                   for i in range(12))
    rep = LayerSimilarityReport(model="sam-tiny", source="a/natural", target="b/bin", measure="domain", definition=d,
                                layers=layers, n_images=16, tokens_per_image=None, seeds=(1, 2), seconds=0.0,
                                floor_test="t-test")
    path = rep.save(tmp_path / "r.json")
    assert run(["--reports", str(path), "--out", str(tmp_path / "o")]) == 0
    plan = json.loads((tmp_path / "o" / "plans" / "r__regimes.json").read_text())
    assert [plan["ranks"][str(i)] for i in range(3, 12)] == [4] * 9 and plan["meta"]["shifted"] == [0, 1, 2]
    assert "blocks [0, 1, 2] shifted beyond the floor" in capsys.readouterr().out
    assert run(["--no-progress"]) == 2

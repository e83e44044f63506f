"""`python -m backend.training`: flags over a JSON config, training, then --evaluate on the run folder."""

from __future__ import annotations

import json

from backend.training.__main__ import main
from backend.training.config import FinetuneConfig


def test_cli_trains_from_config_with_overrides_and_evaluates(tmp_path, capsys):
    cfg = FinetuneConfig(workspace=str(tmp_path), weights="random", dataset="toy:2", steps=5, batch_images=1,
                         max_val_frames=1, run_name="cli")
    (tmp_path / "cfg.json").write_text(cfg.to_json())
    rc = main(["--config", str(tmp_path / "cfg.json"), "--steps", "1", "--method", "repsam", "--ranks",
               '{"0": 8, "11": 2}', "--edge-weight", "0", "--no-progress", "--threads", "1"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    saved = FinetuneConfig.from_json((tmp_path / "runs" / "cli" / "config.json").read_text())
    assert saved.steps == 1 and saved.adapter.ranks == {0: 8, 11: 2} and saved.loss.edge_weight == 0
    assert out["steps"] == 1 and out["trainable"]["encoder"] > 0
    assert main(["--evaluate", str(tmp_path / "runs" / "cli"), "--split", "test", "--max-val-frames", "1"]) == 0
    assert "miou" in capsys.readouterr().out


def test_cli_reports_user_errors(tmp_path, capsys):
    assert main(["--evaluate", str(tmp_path)]) == 2
    assert "not a run folder" in capsys.readouterr().err

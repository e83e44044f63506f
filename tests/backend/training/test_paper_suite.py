"""`--suite paper` on tiny fixtures in the real benchmark layouts: detection, refusal, and a run through a local
worker with a random tiny model (the path a cluster user takes, at toy size)."""

from __future__ import annotations

import json

import pytest

from backend.errors import ConfigError, DatasetError
from backend.training.experiments import SuiteConfig, main
from backend.training.paper_suite import PAPER_FORMATS, find_benchmarks, paper_design


def paper_suite(root, **kw) -> SuiteConfig:
    return SuiteConfig(**paper_design(root, **kw))
from tests.fixtures.datasets import make_bop, make_cleargrasp, make_graspnet, make_ocid, make_wisdom, make_ycbv


def test_the_six_benchmarks_are_found_by_layout(tmp_path):
    make_ocid(tmp_path / "ocid-v1", frames_per_seq=1)
    make_cleargrasp(tmp_path / "cg")
    make_graspnet(tmp_path / "graspnet", scenes=(0, 100, 160))
    make_wisdom(tmp_path / "wisdom-real")
    make_ycbv(tmp_path / "YCB_Video_Dataset")
    make_bop(tmp_path)  # -> lm/
    (tmp_path / "notes").mkdir()
    assert find_benchmarks(tmp_path) == {"ocid": "ocid-v1", "cleargrasp": "cg", "graspnet": "graspnet",
                                         "wisdom": "wisdom-real", "ycbv": "YCB_Video_Dataset", "bop": "lm"}
    suite = paper_suite(tmp_path, weights="random", model="sam-tiny")
    assert len(suite.domains) == 6 and suite.ablation_domains == ("cg",) and suite.batch_images == 8
    assert suite.seeds == (42, 123, 456, 789, 1024) and suite.max_eval_frames is None and suite.cka_images == 500
    with pytest.raises(ConfigError, match="--weights"):
        paper_suite(tmp_path, weights=None)


def test_missing_benchmarks_are_refused_unless_allowed(tmp_path):
    make_wisdom(tmp_path / "WISDOM")
    with pytest.raises(DatasetError, match="lacks OCID, ClearGrasp"):
        paper_suite(tmp_path, weights="random")
    suite = paper_suite(tmp_path, weights="random", allow_missing=True, model="sam-tiny")
    assert suite.domains == ("WISDOM",) and suite.steps == 50 * 1  # 3 training frames, batch 8: one step an epoch
    assert len(PAPER_FORMATS) == 6


def test_paper_suite_through_a_local_worker(tmp_path, capfd):
    make_wisdom(tmp_path / "data" / "WISDOM")
    out, ws = tmp_path / "out", tmp_path / "ws"
    rc = main(["--suite", "paper", "--data-root", str(tmp_path / "data"), "--model", "sam-tiny", "--weights", "random",
               "--allow-missing", "--methods", "zero-shot", "--no-ablations", "--seeds", "42", "--steps", "1",
               "--cka-images", "3", "--workers", "1", "--workspace", str(ws), "--out", str(out), "--threads", "1", "--device", "cpu"])
    printed = capfd.readouterr().out
    assert rc == 0, printed
    cells = [json.loads(p.read_text()) for p in sorted((out / "cells").glob("*.json"))]
    assert sorted(c["variant"] for c in cells) == ["repsam", "repsam-rgb", "zero-shot"]
    assert {c["domain"] for c in cells} == {"WISDOM"} and all(c["eval"]["datasets"] for c in cells)
    header = json.loads((out / "suite.json").read_text())["suite"]
    assert header["batch_images"] == 8 and header["model"] == "sam-tiny" and header["name"] == "paper"
    assert "| repsam |" in printed and "WISDOM" in printed

"""`--suite paper` on tiny fixtures in the real benchmark layouts: detection by layout and refusals."""

from __future__ import annotations

import pytest

from backend.errors import ConfigError, DatasetError
from backend.study.suite import SuiteConfig
from backend.study.paper_suite import PAPER_FORMATS, find_benchmarks, paper_design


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


# The paper suite end to end through local workers and Ray: tests/backend/study/test_suite_jobs.py

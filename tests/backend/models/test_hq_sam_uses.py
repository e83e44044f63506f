"""HQ-SAM from its .pth is compared like any model: in the studio's Engine, the dataset evaluation and the CKA
analysis (the tiny random-weight official model of hq_builders, written as sam_hq_*.pth)."""

from __future__ import annotations


import pytest
import torch

from backend.analysis.layer_shift import AnalysisConfig, paired_layer_similarity
from backend.data.synthetic.generate import generate
from backend.models.loading import load_model
from tests.backend.models.hq_builders import TINY_HQ, build_official_hq
from tests.helpers import checkpoint_runs_everywhere


@pytest.fixture(scope="module")
def pth(tmp_path_factory):
    torch.set_num_threads(1)
    path = tmp_path_factory.mktemp("hq") / "sam_hq_vit_tiny_test.pth"
    torch.save(build_official_hq(**TINY_HQ).state_dict(), path)
    return path


@pytest.fixture(scope="module")
def tabletop(tmp_path_factory):
    return generate("tabletop", 2, tmp_path_factory.mktemp("synth") / "tabletop", seed=3, width=160, height=120)


def test_engine_and_evaluation_run_hq_sam(pth, tabletop, tmp_path):
    checkpoint_runs_everywhere(pth, tabletop, tmp_path, beside=())


def test_paired_cka_of_hq_sam_with_itself_is_one_per_block(pth, tabletop):
    handle = load_model(pth)
    report = paired_layer_similarity(handle, handle, tabletop, config=AnalysisConfig(
        measure="paired", n_images=2, seeds=(1,), tokens_per_image=16))
    assert len(report.values) == TINY_HQ["depth"]
    assert report.values == pytest.approx([1.0] * TINY_HQ["depth"], abs=1e-6)

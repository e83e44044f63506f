"""SAM 2 from Meta's .pt is compared like any model: in the studio's Engine, the dataset evaluation, paired CKA and
the model-agnostic propagation of a clip (the random-weight `sam2-toy` of Meta's own code, written as a .pt)."""

from __future__ import annotations


import numpy as np
import pytest
import torch

from backend.analysis.layer_shift import AnalysisConfig, paired_layer_similarity
from backend.data import open_dataset
from backend.data.synthetic.generate import generate
from backend.models.loading import load_model
from backend.models.predictor import SamPredictor
from backend.sequences import dataset_sequences
from backend.sequences.carry import mask_to_logits
from backend.sequences.protocol import ground_truth, run_protocol
from tests.backend.models.sam2_builders import build_meta_sam2
from tests.helpers import checkpoint_runs_everywhere
from tests.fixtures.sequences import make_ycbv_video

pytestmark = pytest.mark.slow  # Meta's model, a dataset evaluation and a 4-frame clip: ~20 s on a shared CPU


@pytest.fixture(scope="module")
def pt(tmp_path_factory):
    torch.set_num_threads(1)
    path = tmp_path_factory.mktemp("sam2") / "sam2.1_hiera_toy_test.pt"
    torch.save({"model": build_meta_sam2(seed=0).state_dict()}, path)
    return path


@pytest.fixture(scope="module")
def tabletop(tmp_path_factory):
    return generate("tabletop", 2, tmp_path_factory.mktemp("synth") / "tabletop", seed=3, width=160, height=120)


def test_engine_and_evaluation_run_sam2(pt, tabletop, tmp_path):
    checkpoint_runs_everywhere(pt, tabletop, tmp_path, beside=("random:sam-tiny",))


def test_paired_cka_of_sam2_with_itself_is_one_per_block(pt, tabletop):
    handle = load_model(pt)
    report = paired_layer_similarity(handle, handle, tabletop, config=AnalysisConfig(
        measure="paired", n_images=2, seeds=(1,), tokens_per_image=16))
    assert report.values == pytest.approx([1.0] * 5, abs=1e-6)


def test_propagation_uses_sam2s_square_geometry_and_reports_jf(pt, tmp_path):
    # the carried mask enters as SAM 2's mask_input on its square grid (rows 10-50 of 60 -> 11-53 of 64), not on
    # SAM's letterboxed one (rows 5-27)
    m = np.zeros((60, 120), bool)
    m[10:50, 0:60] = True
    low = mask_to_logits(m, image_size=256, low_res_size=64, square=True)
    assert (low[12:52, 1:31] > 0).all() and (low[:9] < 0).all() and (low[55:] < 0).all() and (low[:, 34:] < 0).all()
    make_ycbv_video(tmp_path / "ycbv", n_frames=4, vanish=8, vanish_at=3)
    ds = open_dataset(tmp_path / "ycbv")
    video = [ds[i] for i in dataset_sequences(ds)["video-0048"]]
    pred = SamPredictor(load_model(pt))
    gt = ground_truth(video)
    result = run_protocol(pred, video, gt, "propagate")
    assert set(result["per_object"]) == {str(k) for k in gt} and 0.0 <= result["jf"] <= 1.0
    assert result["clicks"] == len(gt) + result["corrections"]

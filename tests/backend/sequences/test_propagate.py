"""Propagation with the shipped sam-tiny through a YCB-Video video (tests/fixtures/sequences.py): forward and
backward, several objects, a stop where an object leaves, an accepted mask ahead ends a stretch, accepting a
frame promotes its masks, the simulated protocols count clicks and corrections; sequences of a dataset."""

import pytest
import torch

from backend.data import open_dataset
from backend.data.synthetic.domains import domain_config
from backend.data.synthetic.generate import generate
from backend.errors import DatasetError, PromptError
from backend.models.cache import EmbeddingCache
from backend.models.loading import load_model
from backend.models.predictor import SamPredictor
from backend.sequences import PropagationConfig, Track, dataset_sequences, jf_sequence, propagate
from backend.sequences.protocol import ground_truth, run_protocol
from backend.training.metrics import iou
from tests.fixtures.sequences import make_ycbv_video

pytestmark = pytest.mark.slow  # one sam-tiny embedding per frame of a 6-frame video


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    root = tmp_path_factory.mktemp("ycbv")
    make_ycbv_video(root, n_frames=6, vanish=8, vanish_at=4)
    ds = open_dataset(root)
    return [ds[i] for i in dataset_sequences(ds)["video-0048"]]


@pytest.fixture(scope="module")
def predictor():
    torch.set_num_threads(1)
    return SamPredictor(load_model("sam-tiny"), cache=EmbeddingCache(16))


def test_both_directions_carry_every_object_and_stop_where_one_leaves(video, predictor):
    tr = Track(len(video))
    for k in (3, 8):
        tr.accept(k, 2, video[2].instances == k)
    propagate(predictor, video, tr, start=2)
    assert tr.states(3)[2] == "accepted" and tr.states(3).count("") == 0
    for i in (0, 1, 3, 4, 5):  # the box that stays is followed both ways
        assert iou(tr.get(3, i).mask, video[i].instances == 3) > 0.8, i
    s8 = tr.states(8)  # the box that leaves at frame 4 is flagged there and not carried beyond
    assert s8[4] == "flagged" and s8[5] == "" and tr.get(8, 4).reasons and 4 in tr.flagged()
    assert all(s == "propagated" for s in s8[:2] + s8[3:4])
    gt = {k: [f.instances == k for f in video[:4]] for k in (3, 8)}
    assert jf_sequence({k: tr.mask_stack(k, video[0].instances.shape)[:4] for k in (3, 8)}, gt).jf > 0.8


def test_an_accepted_mask_ahead_ends_the_stretch_and_accepting_promotes(video, predictor):
    tr = Track(len(video))
    tr.accept(3, 0, video[0].instances == 3)
    tr.accept(3, 3, video[3].instances == 3)
    propagate(predictor, video, tr, start=0, config=PropagationConfig(direction="forward"))
    assert tr.states(3)[:4] == ["accepted", "propagated", "propagated", "accepted"] and tr.states(3)[4] == ""
    assert tr.accept_frame(1) == [3] and tr.states(3)[1] == "accepted" and tr.get(3, 1).score == 1.0
    with pytest.raises(PromptError, match="no mask at frame 5"):
        tr.accept(3, 5)
    with pytest.raises(PromptError, match="accepted mask at frame 4"):
        propagate(predictor, video, tr, start=4)


def test_protocols_count_clicks_and_corrections(video, predictor):
    gt = ground_truth(video)
    assert sorted(gt) == [3, 8]
    every = run_protocol(predictor, video, gt, "every-frame")
    assert every["clicks"] == 6 + 4 and every["corrections"] == 0  # object 8 is in 4 of the 6 frames
    prop = run_protocol(predictor, video, gt, "propagate")
    assert prop["clicks"] == 2 + prop["corrections"] and prop["jf"] > 0.7
    assert every["jf"] > 0.5 and set(prop["per_object"]) == {"3", "8"}


def test_sequences_of_the_synthetic_sequence_domain_and_of_a_plain_dataset(tmp_path):
    root = generate("sequence", 6, tmp_path / "seq", seed=1, width=64, height=48, splits=(1.0, 0.0, 0.0),
                    config=domain_config("sequence", frames_per_scene=3))
    seqs = dataset_sequences(open_dataset(root))
    assert list(seqs) == ["sequence-0", "sequence-1"] and seqs["sequence-0"] == [0, 1, 2]
    plain = generate("transparent", 2, tmp_path / "tr", seed=1, width=64, height=48)
    with pytest.raises(DatasetError, match="no sequences"):
        dataset_sequences(open_dataset(plain))

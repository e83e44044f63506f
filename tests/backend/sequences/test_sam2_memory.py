"""Propagation with SAM 2's own memory: per-frame parity with Meta's `SAM2VideoPredictor` (the `sam2` package, toy
size, random weights, through Meta's .pt and load_model), the studio's engine routing a SAM 2 model to it (flag,
correct, resume), the `mode` option, and clear errors for what cannot run with memory."""

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from backend.api import Engine, EngineConfig
from backend.data import open_dataset
from backend.errors import CheckpointError, ConfigError, ModelError
from backend.models.loading import load_model
from backend.models.preprocess import prepare_image
from backend.models.sam2_video import Sam2MemoryModel, memory_model
from backend.sequences import PropagationConfig, Track, dataset_sequences
from backend.sequences.memory import Sam2MemoryPropagator, propagation_mode
from backend.sequences.protocol import ground_truth, run_protocol
from backend.training.metrics import iou
from tests.backend.models.sam2_builders import build_meta_sam2
from tests.fixtures.sequences import make_ycbv_video

pytestmark = pytest.mark.slow  # Meta's toy model and 5-frame clips: 1-4 s per test after ~20 s of imports

NO_STOP = PropagationConfig(min_score=0.0, max_score_drop=1.0, max_area_ratio=1e9, max_centroid_shift=1.0)
OBJS = (3, 8)
SEED = 3  # of the random weights: their masks cover about half of each tracked frame (seed 0's: ~89 %)


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    root = tmp_path_factory.mktemp("ycbv")
    make_ycbv_video(root, n_frames=5)
    ds = open_dataset(root)
    return [ds[i] for i in dataset_sequences(ds)["video-0048"]]


@pytest.fixture(scope="module")
def meta_and_ckpt(tmp_path_factory):
    """Meta's video predictor (toy, random) whose object-score head says `present` (a random one says absent on
    every tracked frame, which would leave every mask empty), and its state dict saved as Meta's .pt."""
    torch.set_num_threads(1)
    meta = build_meta_sam2(SEED, video=True)
    with torch.no_grad():
        meta.sam_mask_decoder.pred_obj_score_head.layers[-1].bias.fill_(30.0)
    path = tmp_path_factory.mktemp("ckpt") / "sam2.1_hiera_toy.pt"
    torch.save({"model": meta.state_dict()}, path)
    return meta, path


def _meta_masks(meta, clip, tmp: Path, start: int, reverse: bool) -> dict[int, dict[int, np.ndarray]]:
    """Meta's propagation from the ground-truth masks at `start`: frame -> object -> bool[H, W]. Its frames are
    read from JPEGs and then replaced by the exact model inputs ours uses (the same pixels on both sides)."""
    for i, f in enumerate(clip):
        cv2.imwrite(str(tmp / f"{i:05d}.jpg"), f.rgb[..., ::-1])
    state = meta.init_state(str(tmp))
    state["images"] = torch.stack([prepare_image(f.rgb, meta.image_size, square=True)[0] for f in clip])
    for k in OBJS:
        meta.add_new_mask(state, start, k, clip[start].instances == k)
    out = {}
    for fi, ids, masks in meta.propagate_in_video(state, start_frame_idx=start, reverse=reverse):
        out[fi] = {int(k): (masks[n, 0] > 0).numpy() for n, k in enumerate(ids)}
    return out


@pytest.mark.parametrize("start,direction", [(0, "forward"), (4, "backward")])
def test_memory_masks_match_metas_video_predictor(clip, meta_and_ckpt, tmp_path, start, direction):
    meta, path = meta_and_ckpt
    video = memory_model(load_model(path))  # the image tensors and the memory tensors from Meta's .pt
    assert isinstance(video, Sam2MemoryModel)
    tr = Track(len(clip))
    for k in OBJS:
        tr.accept(k, start, clip[start].instances == k)
    Sam2MemoryPropagator(video).propagate(clip, tr, start=start, config=replace(NO_STOP, direction=direction))
    ref = _meta_masks(meta, clip, tmp_path, start, reverse=direction == "backward")
    tracked = [f for f in range(len(clip)) if f != start]
    assert sorted(ref) == sorted(tracked + [start])
    for f in tracked:
        for k in OBJS:
            ours, theirs = tr.get(k, f), ref[f][k]
            assert ours.state == "propagated" and ours.source == f + (-1 if direction == "forward" else 1)
            assert 0 < theirs.sum() < theirs.size  # a real mask, neither empty nor the whole frame
            assert iou(ours.mask, theirs) >= 0.997, (f, k, iou(ours.mask, theirs))


def test_engine_routes_sam2_to_memory_and_flag_correct_resume_works(tmp_path, meta_and_ckpt):
    make_ycbv_video(tmp_path / "data" / "ycbv", n_frames=5)
    _, ckpt = meta_and_ckpt
    model = str(ckpt)
    with Engine(EngineConfig(data_root=tmp_path / "data", workspace=tmp_path / "ws", disk_cache=False,
                             models=(model, "random:sam2-toy", "random:sam-tiny"))) as eng:
        ds = eng.open_dataset("ycbv")
        f0 = eng.frame(ds, 0)
        # a strict stop rule: SAM 2's masks grow over the frame (random weights), so frame 1 is flagged
        cfg = PropagationConfig(direction="forward", max_area_ratio=1.2)
        eng.propagate(ds, 0, model=model, masks={k: f0.instances == k for k in OBJS}, config=cfg)
        assert set(eng._seq_state()["memory"]) == {eng._predictor(model)[0].model.model_id}  # the memory path ran
        tl = eng.timeline(ds, 0, model=model)
        assert tl["objects"][3][:2] == ["accepted", "flagged"] and tl["flagged"][3] == [1]
        fm = eng.track(ds, 0, model).get(3, 1)
        assert any(r.startswith("area x") for r in fm.reasons) and fm.source == 0
        # the user corrects frame 1 and resumes from it: both accepted masks are SAM 2's memory now
        eng.accept_frame(ds, 1, model=model, masks={k: eng.frame(ds, 1).instances == k for k in OBJS})
        seen = []
        eng.propagate(ds, 1, model=model, config=cfg, on_frame=seen.append)
        tl = eng.timeline(ds, 0, model=model)
        assert seen == [2] and tl["objects"][3][:3] == ["accepted", "accepted", "flagged"]
        # mode `flow` forces the model-agnostic propagator on the same SAM 2 model (another track: another model id)
        eng.propagate(ds, 0, model="random:sam2-toy", masks={3: f0.instances == 3}, config=cfg, mode="flow")
        assert len(eng._seq_state()["memory"]) == 1
        assert eng.timeline(ds, 0, model="random:sam2-toy")["objects"][3][0] == "accepted"
        with pytest.raises(ModelError, match="needs a SAM 2 model"):
            eng.propagate(ds, 0, model="random:sam-tiny", masks={3: f0.instances == 3}, mode="memory")
        with pytest.raises(ConfigError, match="unknown propagation mode"):
            eng.propagate(ds, 0, model=model, mode="optical")


def test_protocol_with_memory_counts_clicks_and_scores(clip, meta_and_ckpt):
    handle = load_model(meta_and_ckpt[1])
    from backend.models.predictor import SamPredictor

    gt = ground_truth(clip)
    r = run_protocol(SamPredictor(handle), clip, gt, "propagate-no-stop",
                     memory=Sam2MemoryPropagator(memory_model(handle)))
    assert r["clicks"] == len([k for k in gt if gt[k][0].any()]) and r["corrections"] == 0
    assert 0.0 <= r["jf"] <= 1.0


def test_bad_input_is_refused_clearly(tmp_path):
    tiny = load_model("random:sam-tiny")
    with pytest.raises(ModelError, match="needs a SAM 2 model"):
        memory_model(tiny)
    with pytest.raises(ModelError, match="mode `memory` needs a SAM 2 model"):
        propagation_mode(tiny, "memory")
    toy = load_model("random:sam2-toy")
    assert propagation_mode(toy, "auto") == "memory" and propagation_mode(tiny, "auto") == "flow"
    assert propagation_mode(toy, "auto", adapter="lora") == "flow"
    with pytest.raises(ModelError, match="adapter 'lora'"):
        propagation_mode(toy, "memory", adapter="lora")
    # Meta's checkpoint without its video memory (an image-only export) cannot propagate with memory
    meta = build_meta_sam2(0)
    image_only = {k: v for k, v in meta.state_dict().items() if not k.startswith(("memory_", "maskmem", "obj_ptr"))}
    torch.save({"model": image_only}, tmp_path / "image_only.pt")
    with pytest.raises(CheckpointError, match="no video memory"):
        memory_model(load_model(tmp_path / "image_only.pt"))
    with pytest.raises(TypeError, match="Sam2MemoryModel"):
        Sam2MemoryPropagator(toy.base)


def test_memory_loads_from_hugging_face_directories(meta_and_ckpt, tmp_path):
    from_pt = memory_model(load_model(meta_and_ckpt[1]))
    from_pt.save_pretrained(tmp_path / "sam2-video")  # a Sam2VideoModel directory (model_type sam2_video)
    handle = load_model(tmp_path / "sam2-video")  # the image path reads its image tensors
    assert handle.spec.family == "sam2"
    again = memory_model(handle)
    want = from_pt.state_dict()
    assert set(again.state_dict()) == set(want)
    assert all(torch.equal(v, want[k]) for k, v in again.state_dict().items())
    handle.base.save_pretrained(tmp_path / "sam2-image")  # an image-only Sam2Model directory has no memory
    with pytest.raises(CheckpointError, match="Sam2VideoModel directory"):
        memory_model(load_model(tmp_path / "sam2-image"))

"""The Engine facade with real parts: a real OCID-layout dataset on disk and a real (random-init) sam-tiny."""

import numpy as np
import pytest

from backend.api import Engine, EngineConfig
from backend.errors import ModelError, PathOutsideRootError
from backend.models.prompt import Prompt
from tests.fixtures.datasets import make_ocid


@pytest.fixture
def engine(tmp_path):
    data = tmp_path / "data"
    make_ocid(data / "OCID-dataset", frames_per_seq=1)
    eng = Engine(EngineConfig(data_root=data, workspace=tmp_path / "ws", models=("random:sam-tiny",)))
    yield eng
    eng.close()


def test_list_and_open_datasets_under_the_root(engine):
    infos = engine.list_datasets()
    assert [i.fmt for i in infos] == ["ocid"]
    ds = engine.open_dataset(infos[0].name)
    assert len(ds) == infos[0].frames > 0
    f = engine.frame(ds, 0)
    pts, cols, pix = engine.point_cloud(f)
    assert pts.shape[0] == cols.shape[0] == pix.shape[0] == int((f.depth > 0).sum())
    with pytest.raises(PathOutsideRootError):
        engine.open_dataset("../")


def test_segment_returns_full_resolution_masks_and_caches_the_embedding(engine):
    f = engine.frame(engine.open_dataset(engine.list_datasets()[0].name), 0)
    names = [m.name for m in engine.list_models()]
    assert names == ["random:sam-tiny"]
    assert not engine.list_models()[0].pretrained and "random init" in engine.list_models()[0].label
    k = int(f.instance_ids[0])
    ys, xs = np.nonzero(f.instances == k)
    prompt = Prompt(points=np.array([[xs.mean(), ys.mean()]]), labels=np.array([1]))
    first = engine.segment(f, prompt, models=names)["random:sam-tiny"]
    assert first.masks.shape == (1, f.height, f.width) and first.masks.dtype == bool
    again = engine.segment(f, prompt, models=names)["random:sam-tiny"]
    assert again.timings["cache_hit"] and not first.timings["cache_hit"]
    np.testing.assert_array_equal(first.masks, again.masks)
    three = engine.segment(f, prompt, models=names, multimask=True)["random:sam-tiny"]
    assert three.masks.shape[0] == 3
    # sam-tiny's masks come through the guided filter, also when one of the three is kept; refine=False: bilinear
    assert first.upscale == three.upscale == "guided"
    plain = engine.segment(f, prompt, models=names, refine=False)["random:sam-tiny"]
    assert plain.upscale == "bilinear" and plain.masks.shape == first.masks.shape
    with pytest.raises(ModelError, match="unknown model"):
        engine.segment(f, prompt, models=["nope"])


def test_score_mask_matches_the_overlapping_instance(engine):
    f = engine.frame(engine.open_dataset(engine.list_datasets()[0].name), 0)
    k = int(f.instance_ids[-1])
    gt = f.instances == k
    s = engine.score_mask(f, gt)
    assert s["instance_id"] == k and s["iou"] == 1.0 and s["boundary_f1"] == 1.0
    half = gt.copy()
    ys, xs = np.nonzero(gt)
    half[ys[: len(ys) // 2], xs[: len(xs) // 2]] = False
    s2 = engine.score_mask(f, half)
    assert s2["instance_id"] == k and 0.3 < s2["iou"] < 0.7

"""YCB-Video (PoseCNN layout) loader: factor_depth 10000, meta.mat intrinsics, keyframe split."""

import numpy as np
import pytest

from backend.data import detect_format, open_dataset
from tests.fixtures.datasets import make_ycbv


@pytest.fixture(scope="module")
def ycbv(tmp_path_factory):
    root = tmp_path_factory.mktemp("YCB_Video_Dataset")
    return root, make_ycbv(root)


def test_frames(ycbv):
    root, truths = ycbv
    assert detect_format(root) == "ycbv"
    ds = open_dataset(root)
    assert sorted(ds.ids) == sorted(truths)
    for f in ds:
        t = truths[f.meta["frame_id"]]
        np.testing.assert_array_equal(f.rgb, t.rgb)  # data_syn RGBA -> RGB
        np.testing.assert_allclose(f.depth, t.depth, atol=6e-5)  # 1e-4 m steps
        np.testing.assert_array_equal(f.semantic, t.objects)
        np.testing.assert_array_equal(f.instances, t.objects)
        assert f.meta["cls_indexes"] == t.extra["classes"]
        assert f.intrinsics.fx == pytest.approx(t.K.fx) and f.intrinsics.cy == pytest.approx(t.K.cy)
    cmu = ds[ds.ids.index("data/0060/000001")]
    assert cmu.meta["intrinsics_source"] == "default (cmu camera)"


def test_keyframe_split(ycbv):
    root, _ = ycbv
    train, val, test = (open_dataset(root, split=s).ids for s in ("train", "val", "test"))
    assert test == ["data/0048/000002"]
    assert val == ["data/0048/000001", "data/0048/000003"]  # val.txt minus keyframes
    assert "data_syn/000000" in train and len(train) == 5
    assert not (set(train) & set(val)) and not (set(val) & set(test)) and not (set(train) & set(test))

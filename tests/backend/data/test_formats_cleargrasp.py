"""ClearGrasp loader: EXR depth, sensor vs ground-truth depth, instances, real masks, folder splits."""

import numpy as np
import pytest

from backend.data import detect_format, open_dataset
from backend.errors import CorruptFrameError
from tests.fixtures.datasets import make_cleargrasp, same_partition


@pytest.fixture(scope="module")
def cg(tmp_path_factory):
    root = tmp_path_factory.mktemp("cleargrasp")
    return root, make_cleargrasp(root)


def test_detection_at_every_level(cg):
    root, _ = cg
    for sub in ("", "cleargrasp-dataset-train", "cleargrasp-dataset-test-val",
                "cleargrasp-dataset-train/cup-with-waves-train", "cleargrasp-dataset-test-val/real-test/d415",
                "cleargrasp-dataset-test-val/real-test"):
        assert detect_format(root / sub) == "cleargrasp", sub


def test_synthetic_frames(cg):
    root, truths = cg
    ds = open_dataset(root, split="synthetic-test")
    assert len(ds) == 2
    for f in ds:
        t = truths[f.meta["frame_id"]]
        assert f.meta["synthetic"]
        np.testing.assert_allclose(f.meta["depth_gt"], t.depth, rtol=1e-3)  # HALF EXR
        assert np.all(f.depth[t.objects > 0] == 0)  # the robot's sensor misses the glass
        np.testing.assert_allclose(f.depth[t.objects == 0], t.depth[t.objects == 0], rtol=1e-3)
        np.testing.assert_array_equal(f.instances, t.objects)  # 100 + k - 1 -> k
        np.testing.assert_array_equal(f.semantic, (t.objects > 0).astype(np.int32))
        assert f.intrinsics.fx == pytest.approx(t.K.fx) and f.intrinsics.cy == pytest.approx(t.K.cy)
        assert np.abs(f.rgb.astype(int) - t.rgb).mean() < 6  # JPEG
        assert set(f.meta["objects"]) >= set(f.instance_ids.tolist())


def test_real_frames(cg):
    root, truths = cg
    ds = open_dataset(root / "cleargrasp-dataset-test-val", split="real-test")
    assert len(ds) == 4
    for f in ds:
        t = truths["cleargrasp-dataset-test-val/" + f.meta["frame_id"]]
        assert not f.meta["synthetic"]
        np.testing.assert_allclose(f.depth, t.extra["sensor"], rtol=1e-3)
        np.testing.assert_allclose(f.meta["depth_gt"], t.extra["gt"], rtol=1e-3)  # NaN/Inf holes -> 0
        assert same_partition(f.instances, t.objects) and f.instances.max() == 3
        assert f.intrinsics.fx == pytest.approx(t.K.fx) and f.intrinsics.cx == pytest.approx(t.K.cx)
    assert open_dataset(root, split="real-test")[0].intrinsics.width == 64
    flat = open_dataset(root / "cleargrasp-dataset-test-val/real-val/d435")
    assert flat.ids == ["000000080", "000000081"] and flat[1].meta["official_split"] == "real-val"


def test_splits(cg):
    root, truths = cg
    train, val = open_dataset(root, split="train").ids, open_dataset(root, split="val").ids
    test = open_dataset(root, split="test").ids
    assert len(val) == 2 and len(train) == 8  # 10 % of each object's 5 train frames -> 1 each (rounded, >= 1)
    assert {i.split("/")[1] for i in val} == {"cup-with-waves-train", "heart-bath-bomb-train"}
    assert not set(train) & set(val) and not (set(train) | set(val)) & set(test)
    assert len(test) == 2 + 4
    assert open_dataset(root, split="val").ids == val
    assert sorted(open_dataset(root).ids) == sorted(truths)


def test_corrupt_exr_named(tmp_path):
    make_cleargrasp(tmp_path)
    bad = tmp_path / "cleargrasp-dataset-train/cup-with-waves-train/depth-imgs-rectified/000000000-depth-rectified.exr"
    bad.write_bytes(b"v/1\x01 not an exr")
    ds = open_dataset(tmp_path / "cleargrasp-dataset-train")
    with pytest.raises(CorruptFrameError, match="000000000-depth-rectified.exr"):
        ds[0]
    assert len(list(ds)) == len(ds) - 1 and len(ds.skipped) == 1

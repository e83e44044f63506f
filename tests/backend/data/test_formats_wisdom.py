"""WISDOM loader: metric depth from depth_ims_numpy, .intr intrinsics, sim-train / real-test splits."""

import numpy as np
import pytest

from backend.data import detect_format, open_dataset
from backend.errors import DatasetError
from tests.fixtures.datasets import make_wisdom


@pytest.fixture(scope="module")
def wisdom(tmp_path_factory):
    root = tmp_path_factory.mktemp("wisdom")
    return root, make_wisdom(root)


def test_detection(wisdom):
    root, _ = wisdom
    for sub in ("", "wisdom-real", "wisdom-real/high-res", "wisdom-sim"):
        assert detect_format(root / sub) == "wisdom", sub


def test_real_frames(wisdom):
    root, truths = wisdom
    ds = open_dataset(root / "wisdom-real")
    assert len(ds) == 4
    for f in ds:
        t = truths["wisdom-real/" + f.meta["frame_id"]]
        np.testing.assert_array_equal(f.depth, t.depth)
        np.testing.assert_array_equal(f.rgb, t.rgb)
        np.testing.assert_array_equal(f.instances, t.objects)
        assert f.intrinsics == t.K and f.meta["intrinsics_source"] == "camera_intrinsics.intr"
    low = open_dataset(root / "wisdom-real", camera="low-res")
    assert len(low) == 2 and low[0].meta["intrinsics_source"] == "default"


def test_sim_frames_use_depth_as_image(wisdom):
    root, truths = wisdom
    f = open_dataset(root / "wisdom-sim")[0]
    assert f.meta["rgb_is_depth"] and f.semantic is None
    np.testing.assert_array_equal(f.rgb, truths["wisdom-sim/image_000000"].rgb)


def test_without_numpy_depth_is_flagged_not_metric(tmp_path):
    make_wisdom(tmp_path)
    for p in (tmp_path / "wisdom-sim/depth_ims_numpy").glob("*.npy"):
        p.unlink()
    f = open_dataset(tmp_path / "wisdom-sim")[0]
    assert not f.meta["depth_metric"] and not f.depth.any() and f.meta["depth_normalized"].max() > 0.1


def test_paper_splits(wisdom):
    root, _ = wisdom
    ids = {s: open_dataset(root, split=s).ids for s in ("train", "val", "test")}
    assert ids["train"] == [f"wisdom-sim/image_{i:06d}" for i in (0, 1, 2)]
    assert ids["val"] == ["wisdom-sim/image_000003"]
    assert ids["test"] == [f"wisdom-real/high-res/image_{i:06d}" for i in (1, 2, 3)]
    assert open_dataset(root, split="real-train").ids == ["wisdom-real/high-res/image_000000"]
    one = open_dataset(root / "wisdom-real/high-res", split="train").ids
    assert one == ["image_000000"]
    with pytest.raises(DatasetError, match="val"):
        open_dataset(root / "wisdom-sim", split="val").ids

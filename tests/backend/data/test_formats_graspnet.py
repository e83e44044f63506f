"""GraspNet loader: camera choice, one-based label ids, meta.mat intrinsics, scene-range splits."""

import numpy as np
import pytest

from backend.data import detect_format, open_dataset
from backend.data.formats.graspnet import GRASPNET_SPLITS
from backend.errors import DatasetError
from tests.fixtures.datasets import GRASPNET_SCENES, make_graspnet


@pytest.fixture(scope="module")
def gn(tmp_path_factory):
    root = tmp_path_factory.mktemp("graspnet")
    return root, make_graspnet(root)


def test_detection(gn):
    root, _ = gn
    assert detect_format(root) == detect_format(root / "scenes") == detect_format(root / "scenes/scene_0100") == "graspnet"


@pytest.mark.parametrize("camera", ["realsense", "kinect"])
def test_frames_per_camera(gn, camera):
    root, truths = gn
    ds = open_dataset(root, camera=camera)
    assert len(ds) == len(GRASPNET_SCENES)
    for f in ds:
        t = truths[(camera, f.meta["frame_id"])]
        np.testing.assert_array_equal(f.rgb, t.rgb)
        np.testing.assert_allclose(f.depth, t.depth, atol=6e-4)
        np.testing.assert_array_equal(f.instances, t.objects)  # obj_id + 1, background/table 0
        np.testing.assert_array_equal(f.semantic, t.objects)
        assert f.meta["obj_ids"] == t.extra["obj_ids"] and f.meta["camera"] == camera
        assert f.intrinsics == t.K


def test_bad_camera_and_single_scene(gn):
    root, _ = gn
    with pytest.raises(DatasetError, match="camera"):
        open_dataset(root, camera="zed")
    assert open_dataset(root / "scenes/scene_0130").ids == ["scene_0130/0000"]


def test_scene_splits(gn):
    root, _ = gn
    got = {s: {int(i[6:10]) for i in open_dataset(root, split=s).ids} for s in GRASPNET_SPLITS}
    assert got["train"] == {0, 1, 99} and got["val"] == {100, 119} and got["test"] == {120, 130, 160, 189}
    assert got["test_seen"] == {100, 119, 120} and got["test_similar"] == {130} and got["test_novel"] == {160, 189}
    assert got["train"] | got["val"] | got["test"] == set(GRASPNET_SCENES)
    with pytest.raises(DatasetError, match="split"):
        open_dataset(root, split="everything")

"""BOP loader: depth_scale per image, mask_visib instances, obj_id classes, holdout and folder splits."""

import numpy as np
import pytest

from backend.data import detect_format, open_dataset
from backend.errors import CorruptFrameError
from tests.fixtures.datasets import make_bop


@pytest.fixture(scope="module")
def bop(tmp_path_factory):
    root = tmp_path_factory.mktemp("bop")
    return root / "lm", make_bop(root, images_per_scene=20)


def test_detection_levels(bop):
    root, _ = bop
    for sub in ("", "test", "test/000002", "train_pbr"):
        assert detect_format(root / sub) == "bop", sub


def test_frames(bop):
    root, truths = bop
    ds = open_dataset(root)
    assert sorted(ds.ids) == sorted(truths)
    for f in ds:
        t = truths[f.meta["frame_id"]]
        tol = 6e-4 if f.meta["bop_folder"] == "test" else 6e-5  # 1 mm vs 0.1 mm steps
        np.testing.assert_allclose(f.depth, t.depth, atol=tol)
        np.testing.assert_array_equal(f.instances, t.objects)
        np.testing.assert_array_equal(f.semantic, t.extra["semantic"])
        assert f.meta["obj_ids"] == t.extra["obj_ids"]
        assert f.intrinsics == t.K
        assert f.meta["partial_annotation"] == (f.meta["bop_folder"] == "test")
    assert ds[ds.ids.index("train_pbr/000000/000001")].meta["depth_scale"] == 0.1


def test_holdout_per_scene(bop):
    root, truths = bop
    parts = {s: open_dataset(root, split=s).ids for s in ("train", "val", "test")}
    test_ids = sorted(i for i in truths if i.startswith("test/"))
    assert sorted(sum(parts.values(), [])) == test_ids
    assert len(set(sum(parts.values(), []))) == len(test_ids)
    for scene in ("test/000001", "test/000002"):  # 15 % of every object's images held out for testing
        assert sum(i.startswith(scene) for i in parts["test"]) == 3
        assert sum(i.startswith(scene) for i in parts["train"]) == 14
    assert open_dataset(root, split="test").ids == parts["test"]
    assert open_dataset(root, split="bop-train_pbr").ids == ["train_pbr/000000/000000", "train_pbr/000000/000001"]
    bop19 = open_dataset(root, split="bop19").ids
    assert bop19 and all(int(i[-6:]) % 3 == 0 and i.startswith("test/") for i in bop19)


def test_missing_mask_named(tmp_path):
    make_bop(tmp_path, images_per_scene=2)
    (tmp_path / "lm/test/000001/mask_visib/000001_000000.png").unlink()
    ds = open_dataset(tmp_path / "lm", split="bop-test")
    with pytest.raises(CorruptFrameError, match="000001_000000.png"):
        ds[1]


def test_holdout_by_scene_when_scenes_are_single_images(tmp_path):
    make_bop(tmp_path, images_per_scene=1)
    root = tmp_path / "lm"
    parts = {s: open_dataset(root, split=s).ids for s in ("train", "val", "test")}
    pool = [i for i in open_dataset(root).ids if i.startswith("test/")]
    assert sorted(sum(parts.values(), [])) == sorted(pool)
    assert len(pool) == 2  # the fixture's two single-image test scenes
    assert parts["train"] == sorted(pool) and not parts["val"] and not parts["test"]  # too few to hold a scene out
    scenes = {s: {i.rsplit("/", 1)[0] for i in ids} for s, ids in parts.items()}
    assert not (scenes["train"] & scenes["test"]) and not (scenes["train"] & scenes["val"])

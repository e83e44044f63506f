"""OCID loader: depth in metres, fitted intrinsics, background ids, sequence splits, sub-trees."""

import numpy as np
import pytest

from backend.data import detect_format, open_dataset
from backend.data.imageio import read_pcd
from backend.errors import CorruptFrameError
from tests.fixtures.datasets import make_ocid


@pytest.fixture(scope="module")
def ocid(tmp_path_factory):
    root = tmp_path_factory.mktemp("OCID-dataset")
    return root, make_ocid(root)


def test_detects_top_and_subtree(ocid):
    root, _ = ocid
    assert detect_format(root) == "ocid"
    assert detect_format(root / "ARID20" / "floor") == "ocid"


def test_frames_match_truth(ocid):
    root, truths = ocid
    ds = open_dataset(root)
    assert len(ds) == len(truths)
    for frame in ds:
        t = truths[frame.meta["frame_id"]]
        np.testing.assert_array_equal(frame.rgb, t.rgb)
        assert frame.depth.dtype == np.float32
        np.testing.assert_allclose(frame.depth, t.depth, atol=6e-4)
        # floor (1) and table (2) ids become background; objects keep their partition, renumbered 1..N
        np.testing.assert_array_equal(frame.instances, t.objects)
        K = frame.intrinsics
        assert K.fx == pytest.approx(t.K.fx, abs=1e-2) and K.fy == pytest.approx(t.K.fy, abs=1e-2)
        assert K.cx == pytest.approx(t.K.cx, abs=1e-2) and K.cy == pytest.approx(t.K.cy, abs=1e-2)
        assert frame.meta["intrinsics_source"].startswith("fit to")
        assert frame.meta["subset"] == ("table" if "/table/" in frame.meta["frame_id"] else "floor")


def test_pcd_reader_agrees_with_open3d(ocid):
    o3d = pytest.importorskip("open3d")
    root, _ = ocid
    pcd = next((root / "ARID20/floor/bottom/seq01/pcd").glob("*.pcd"))
    xyz, w, h = read_pcd(pcd)
    ref = np.asarray(o3d.io.read_point_cloud(str(pcd), remove_nan_points=False, remove_infinite_points=False).points)
    assert (w, h) == (64, 48) and ref.shape == xyz.shape
    np.testing.assert_allclose(xyz, ref, rtol=1e-6, equal_nan=True)


def test_sequence_splits_disjoint_cover_deterministic(ocid):
    root, truths = ocid
    parts = {s: open_dataset(root, split=s).ids for s in ("train", "val", "test")}
    seqs = {s: {i.rsplit("/", 1)[0] for i in ids} for s, ids in parts.items()}
    assert all(seqs.values())
    assert not (seqs["train"] & seqs["val"]) and not (seqs["train"] & seqs["test"]) and not (seqs["val"] & seqs["test"])
    assert sorted(sum(parts.values(), [])) == sorted(truths)
    assert open_dataset(root, split="train").ids == parts["train"]
    floor = open_dataset(root, split="test-floor").ids
    assert set(floor) <= set(parts["test"]) and all("/floor/" in i for i in floor)
    assert all("/table/" in i for i in open_dataset(root, split="table").ids)


def test_subtree_keeps_the_same_split(ocid):
    root, _ = ocid
    sub = open_dataset(root / "ARID20", split="train").ids
    full = open_dataset(root, split="train").ids
    assert sub == [i for i in full if i.startswith("ARID20/")]
    assert open_dataset(root / "ARID10" / "table").ids == [i for i in open_dataset(root).ids if i.startswith("ARID10/table/")]


def test_corrupt_png_skipped_or_raised(tmp_path):
    truths = make_ocid(tmp_path, sequences=("ARID20/floor/bottom/seq01",), frames_per_seq=3)
    bad = sorted((tmp_path / "ARID20/floor/bottom/seq01/depth").glob("*.png"))[1]
    bad.write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    ds = open_dataset(tmp_path)
    frames = list(ds)
    assert len(frames) == len(truths) - 1 and len(ds.skipped) == 1
    assert bad.name in ds.skipped[0][1]
    with pytest.raises(CorruptFrameError, match=bad.name):
        list(open_dataset(tmp_path, strict=True))


@pytest.mark.parametrize("folder", ["depth", "label"])
def test_mismatched_sizes_named(tmp_path, folder):
    make_ocid(tmp_path, sequences=("ARID20/floor/bottom/seq01",), frames_per_seq=1)
    lab = next((tmp_path / "ARID20/floor/bottom/seq01" / folder).glob("*.png"))
    import cv2

    cv2.imwrite(str(lab), np.zeros((10, 12), np.uint16))
    with pytest.raises(CorruptFrameError, match="same size") as e:
        open_dataset(tmp_path)[0]
    assert lab.name in str(e.value)

"""open_dataset / detect_format across every fixture layout, and the bad-input errors."""

import json

import pytest

from backend.data import detect_format, open_dataset, registered_formats
from backend.errors import DatasetError
from tests.fixtures.datasets import make_bop, make_cleargrasp, make_graspnet, make_ocid, make_wisdom, make_ycbv

BUILDERS = {
    "ocid": lambda r: make_ocid(r, sequences=("ARID20/floor/bottom/seq01",), frames_per_seq=1),
    "cleargrasp": make_cleargrasp,
    "graspnet": lambda r: make_graspnet(r, scenes=(0,)),
    "wisdom": make_wisdom,
    "ycbv": make_ycbv,
    "bop": lambda r: make_bop(r, images_per_scene=1) and None,
}


@pytest.fixture(scope="module")
def roots(tmp_path_factory):
    out = {}
    for name, build in BUILDERS.items():
        root = tmp_path_factory.mktemp(name)
        build(root)
        out[name] = root / "lm" if name == "bop" else root
    return out


@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_each_layout_is_detected_by_exactly_its_format(roots, name):
    root = roots[name]
    mine = {n for n, spec in registered_formats().items() if spec.detect(root)}
    assert mine == {name}
    ds = open_dataset(root)
    assert ds.fmt == name and len(ds) > 0
    f = ds[0]
    assert f.meta["dataset"] == name and f.depth.dtype.name == "float32" and f.instances.dtype.name == "int32"
    assert (f.depth >= 0).all() and f.intrinsics.width == f.width


def test_repsam_layout_not_claimed(tmp_path):
    (tmp_path / "metadata.json").write_text(json.dumps({"format": "repsam"}))
    for sub in ("rgb", "depth", "instances"):
        (tmp_path / sub).mkdir()
    ours = {"ocid", "cleargrasp", "graspnet", "wisdom", "ycbv", "bop"}
    assert not {n for n in ours if registered_formats()[n].detect(tmp_path)}


def test_missing_root(tmp_path):
    with pytest.raises(DatasetError, match="does not exist"):
        open_dataset(tmp_path / "nope")


def test_unknown_layout(tmp_path):
    (tmp_path / "images").mkdir()
    with pytest.raises(DatasetError, match="no layout"):
        detect_format(tmp_path)
    with pytest.raises(DatasetError, match="unknown dataset format"):
        open_dataset(tmp_path, fmt="kitti")


def test_wrong_explicit_format_and_camera(roots):
    with pytest.raises(DatasetError):
        open_dataset(roots["ocid"], fmt="graspnet").ids
    with pytest.raises(DatasetError, match="single sensor"):
        open_dataset(roots["ocid"], camera="kinect")


def test_index_errors(roots):
    ds = open_dataset(roots["ocid"])
    with pytest.raises(IndexError):
        ds[len(ds)]
    assert ds[-1].meta["index"] == len(ds) - 1 and len(ds[0:1]) == 1

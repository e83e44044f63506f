"""File readers: bit depths kept, EXR round trip, and corrupt files reported with their name."""

import numpy as np
import pytest
import scipy.io

from backend.data.imageio import (read_depth_png, read_exr, read_exr_channel, read_image, read_json, read_mat,
                                  read_npy, read_pcd, read_rgb, write_exr, write_json, write_png)
from backend.errors import CorruptFrameError
from tests.fixtures.datasets import write_pcd


def test_png_16bit_unchanged_and_depth_units(tmp_path):
    d = np.arange(48 * 64, dtype=np.uint16).reshape(48, 64) * 13
    write_png(tmp_path / "d.png", d)
    back = read_image(tmp_path / "d.png")
    assert back.dtype == np.uint16 and np.array_equal(back, d)
    np.testing.assert_allclose(read_depth_png(tmp_path / "d.png", metres_per_unit=1e-3), d / 1000.0, rtol=1e-6)


def test_rgb_order_and_grey(tmp_path):
    rgb = np.zeros((4, 5, 3), np.uint8)
    rgb[..., 0] = 200
    write_png(tmp_path / "c.png", rgb, rgb=True)
    assert read_rgb(tmp_path / "c.png")[0, 0].tolist() == [200, 0, 0]
    write_png(tmp_path / "g.png", np.full((4, 5), 7, np.uint8))
    assert read_rgb(tmp_path / "g.png").shape == (4, 5, 3)


@pytest.mark.parametrize("half", [True, False])
def test_exr_round_trip(tmp_path, half):
    a = np.linspace(0.5, 2.0, 48 * 64, dtype=np.float32).reshape(48, 64)
    write_exr(tmp_path / "a.exr", {"R": a, "G": a, "B": a}, half=half)
    chans = read_exr(tmp_path / "a.exr")
    assert set(chans) == {"R", "G", "B"}
    np.testing.assert_allclose(read_exr_channel(tmp_path / "a.exr"), a, rtol=1e-3 if half else 0)


def test_corrupt_and_missing_files_named(tmp_path):
    for name, reader in [("x.png", read_image), ("x.exr", read_exr), ("x.npy", read_npy), ("x.mat", read_mat),
                         ("x.json", read_json), ("x.pcd", read_pcd)]:
        p = tmp_path / name
        with pytest.raises(CorruptFrameError, match="missing"):
            reader(p)
        p.write_bytes(b"\x00\x01 definitely not a valid file {")
        with pytest.raises(CorruptFrameError, match=name):
            reader(p)
    (tmp_path / "e.png").write_bytes(b"")
    with pytest.raises(CorruptFrameError, match="empty"):
        read_image(tmp_path / "e.png")


def test_mat_json_and_truncated_pcd(tmp_path):
    scipy.io.savemat(tmp_path / "m.mat", {"factor_depth": np.array([[1000.0]])})
    assert read_mat(tmp_path / "m.mat")["factor_depth"][0, 0] == 1000.0
    write_json(tmp_path / "j.json", {"a": [1, 2]})
    assert read_json(tmp_path / "j.json") == {"a": [1, 2]}
    xyz = np.random.default_rng(0).random((6, 8, 3)).astype(np.float32)
    write_pcd(tmp_path / "p.pcd", xyz, np.zeros((6, 8, 3), np.uint8), np.zeros((6, 8), np.uint32))
    got, w, h = read_pcd(tmp_path / "p.pcd")
    assert (w, h) == (8, 6) and np.array_equal(got, xyz.reshape(-1, 3))
    raw = (tmp_path / "p.pcd").read_bytes()
    (tmp_path / "p.pcd").write_bytes(raw[:-40])
    with pytest.raises(CorruptFrameError, match="truncated"):
        read_pcd(tmp_path / "p.pcd")

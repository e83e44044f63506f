"""RGBDFrame / CameraIntrinsics invariants the loaders rely on."""

import json

import numpy as np
import pytest

from backend.data import CameraIntrinsics, RGBDFrame
from backend.errors import DatasetError


def _frame(**kw):
    K = CameraIntrinsics(50.0, 50.0, 31.5, 23.5, 64, 48)
    args = dict(rgb=np.zeros((48, 64, 3), np.uint8), depth=np.ones((48, 64), np.float32), intrinsics=K,
                instances=np.zeros((48, 64), np.int32))
    args.update(kw)
    return RGBDFrame(**args)


def test_depth_sanitized():
    d = np.ones((48, 64), np.float64)
    d[0, 0], d[0, 1], d[0, 2] = np.nan, np.inf, -1.0
    f = _frame(depth=d)
    assert f.depth.dtype == np.float32 and f.depth[0, :3].tolist() == [0, 0, 0] and f.depth[1, 1] == 1


def test_mismatched_sizes_rejected():
    with pytest.raises(DatasetError, match="sizes must match"):
        _frame(depth=np.ones((47, 64), np.float32))
    with pytest.raises(DatasetError, match="scaled"):
        _frame(intrinsics=CameraIntrinsics(50.0, 50.0, 31.5, 23.5, 640, 480))


def test_intrinsics_round_trip_and_scaling():
    K = CameraIntrinsics(500.0, 501.0, 319.5, 239.5, 640, 480)
    assert CameraIntrinsics.from_dict(json.loads(json.dumps(K.to_dict()))) == K
    half = K.scaled(320, 240)
    assert half.fx == 250.0 and half.cx == pytest.approx(159.5)
    with pytest.raises(ValueError, match="fx"):
        CameraIntrinsics(-1.0, 1.0, 0.0, 0.0, 2, 2)


def test_instance_ids_exclude_background():
    inst = np.zeros((48, 64), np.int32)
    inst[1, 1], inst[2, 2] = 4, 2
    assert _frame(instances=inst).instance_ids.tolist() == [2, 4]

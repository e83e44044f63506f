"""Depth -> colour registration against the renderer's own colour-camera depth, through real bags (ROS
`/tf_static` and the RealSense Viewer tree with its `Depth Units`), and pairing with jittered timestamps and a
dropped frame."""

from __future__ import annotations

import numpy as np
import pytest

from backend.data import open_dataset
from backend.data.recording import RecordingConfig, RecordingDataset, pair_by_time, register_depth
from backend.data.recording.writer import write_recording
from tests.fixtures.recordings import T_COLOUR_DEPTH, render_rig, stamps


@pytest.fixture(scope="module")
def rig():
    return render_rig(3, width=96, height=72, depth_size=(80, 60))


def within_1cm(reg: np.ndarray, truth: np.ndarray) -> float:
    """Fraction of the colour pixels with true depth whose registered depth is within 1 cm."""
    valid = truth > 0
    return float((np.abs(reg - truth)[valid] < 0.01).mean())


def _write(path, rig, **kw):
    t = stamps(len(rig.colour))
    return write_recording(path, [(ti, f.rgb) for ti, f in zip(t, rig.colour)],
                           [(ti + 2_000_000, f.depth) for ti, f in zip(t, rig.depth)],
                           colour_k=rig.colour_k, depth_k=rig.depth_k, **kw)


def test_registration_matches_the_renderers_colour_depth(rig):
    good = [within_1cm(register_depth(d.depth, rig.depth_k, rig.colour_k, T_COLOUR_DEPTH), c.depth)
            for c, d in zip(rig.colour, rig.depth)]
    wrong = [within_1cm(register_depth(d.depth, rig.depth_k, rig.colour_k, np.eye(4)), c.depth)
             for c, d in zip(rig.colour, rig.depth)]
    print(f"fraction within 1 cm: known extrinsic {np.mean(good):.3f}, identity instead {np.mean(wrong):.3f}")
    # the rest: colour pixels the depth camera cannot see (occlusion, ~2 %) and mixed pixels on depth edges,
    # where the lower-resolution depth camera has no sample of the nearer surface (~3 %)
    assert min(good) > 0.93
    assert max(wrong) < 0.85


def test_identity_registration_is_exact_and_holes_stay_zero():
    from backend.data.frame import CameraIntrinsics

    k = CameraIntrinsics(50.0, 50.0, 15.5, 11.5, 32, 24)
    depth = np.random.default_rng(0).uniform(0.4, 2.0, (24, 32)).astype(np.float32)
    depth[5:9, 3:7] = 0
    reg = register_depth(depth, k, k, np.eye(4))
    assert np.array_equal(reg, depth)
    far = np.eye(4)
    far[0, 3] = 10.0  # moved 10 m sideways: nothing lands in the image
    assert not register_depth(depth, k, k, far).any()


@pytest.mark.parametrize("kind,name", [("ros1", "tf.bag"), ("mcap", "tf_mcap")])
def test_a_bag_with_tf_static_is_registered_to_colour(tmp_path, rig, kind, name):
    ds = open_dataset(_write(tmp_path / name, rig, kind=kind, T_colour_depth=T_COLOUR_DEPTH))
    assert not ds.plan.aligned and ds.plan.extrinsic_source.startswith("/tf_static")
    assert np.allclose(ds.plan.T_colour_depth, T_COLOUR_DEPTH, atol=1e-9)
    f = ds[1]
    assert f.depth.shape == rig.colour[1].depth.shape and f.intrinsics == rig.colour_k
    assert within_1cm(f.depth, rig.colour[1].depth) > 0.93
    ds.close()


def test_realsense_viewer_tree_with_depth_units_and_extrinsics(tmp_path, rig):
    path = _write(tmp_path / "d435.bag", rig, kind="ros1", layout="realsense", depth_scale=0.0001,
                  T_colour_depth=T_COLOUR_DEPTH)
    ds = open_dataset(path)
    plan = ds.plan
    assert plan.realsense and plan.colour_topic == "/device_0/sensor_1/Color_0/image/data"
    assert "/device_0/sensor_0/Infrared_1/image/data" in ds.source.topics  # mono8, not taken for colour
    assert not plan.aligned  # both streams have the same (empty) frame id: the extrinsics decide
    assert plan.depth_scale == pytest.approx(0.0001) and "Depth Units" in plan.depth_scale_source
    assert plan.depth_info == "/device_0/sensor_0/Depth_0/info/camera_info"
    assert np.allclose(plan.T_colour_depth, T_COLOUR_DEPTH, atol=1e-6)
    assert within_1cm(ds[0].depth, rig.colour[0].depth) > 0.93  # 0.1 mm units read as such
    ds.close()
    wrong = RecordingDataset(path, config=RecordingConfig(depth_scale=0.001))  # ignoring Depth Units: 10x too far
    assert within_1cm(wrong[0].depth, rig.colour[0].depth) < 0.05
    wrong.close()


def test_pairing_with_jitter_and_a_dropped_depth_frame(tmp_path, rig):
    n = 8
    tc = stamps(n, jitter_ns=3_000_000, seed=1)
    td = [t + d for t, d in zip(stamps(n), np.random.default_rng(2).integers(-4_000_000, 4_000_000, n))]
    del td[5]  # the depth camera dropped frame 5
    frames = [rig.colour[i % 3] for i in range(n)]
    write_recording(tmp_path / "drop", [(t, f.rgb) for t, f in zip(tc, frames)],
                    [(t, frames[i if i < 5 else i + 1].depth) for i, t in enumerate(td)],
                    colour_k=rig.colour_k, depth_k=rig.colour_k, depth_topic="/cam/aligned_depth_to_color/image_raw")
    ds = open_dataset(tmp_path / "drop")
    p = ds.pairing
    assert len(ds) == n - 1 and p.unpaired_colour == [5] and p.unpaired_depth == []
    assert [(q.colour, q.depth) for q in p.pairs] == [(i, i if i < 5 else i - 1) for i in range(n) if i != 5]
    assert len(p.gaps) == 1 and p.gaps[0] == (tc[4], tc[6])
    assert "7 pairs" in p.summary() and "1 colour" in p.summary()
    frames = list(ds)
    assert [f.meta["colour_index"] for f in frames] == [0, 1, 2, 3, 4, 6, 7]
    assert [i for i, f in enumerate(frames) if "gap_before_s" in f.meta] == [5]  # frame 6 follows the gap
    assert frames[5].meta["gap_before_s"] == pytest.approx((tc[6] - tc[4]) / 1e9)
    ds.close()


def test_pairing_never_pairs_beyond_the_tolerance_and_is_one_to_one():
    p = pair_by_time([0, 100, 200, 300], [5, 150, 151, 290], tolerance_ns=20)
    assert [(q.colour, q.depth) for q in p.pairs] == [(0, 0), (3, 3)]
    assert p.unpaired_colour == [1, 2] and p.unpaired_depth == [1, 2]
    p = pair_by_time([0, 10], [4], tolerance_ns=20)  # two colour frames near one depth frame: only the nearest
    assert [(q.colour, q.depth) for q in p.pairs] == [(0, 0)] and p.unpaired_colour == [1]
    with pytest.raises(ValueError):
        pair_by_time([0], [0], tolerance_ns=-1)


def test_header_stamps_pair_what_arrival_times_would_not(tmp_path, rig):
    """Depth arrives 25 ms after its capture (a busy USB bus): by bag time it pairs with the next colour frame,
    by header stamp (capture time) with its own; stamps out of arrival order map back to their messages."""
    from backend.data.recording.writer import BagWriter

    n = 4
    cap = stamps(n)
    for kind, name in (("ros1", "late.bag"), ("ros2", "late")):
        w = BagWriter(tmp_path / name, kind=kind)
        for i, t in enumerate(cap):
            f = rig.colour[i % 3]
            for topic, info, arr, enc, arrive in (
                    ("/cam/color/image_raw", "/cam/color/camera_info", f.rgb, "rgb8", t + 2_000_000),
                    ("/cam/aligned_depth_to_color/image_raw", "/cam/aligned_depth_to_color/camera_info",
                     np.round(f.depth * 1000).astype(np.uint16), "16UC1", t + 27_000_000)):
                hdr = w.header(t, "cam")
                w.write(info, w._t("sensor_msgs/msg/CameraInfo")(**_info_fields(w, hdr, rig.colour_k)), arrive)
                w.write(topic, w._t("sensor_msgs/msg/Image")(
                    header=hdr, height=arr.shape[0], width=arr.shape[1], encoding=enc, is_bigendian=0,
                    step=arr.strides[0], data=np.frombuffer(arr.tobytes(), np.uint8)), arrive)
        w.close()
        by_bag = RecordingDataset(tmp_path / name)
        # by arrival, each depth frame lands 8 ms from the NEXT colour frame: the wrong frames pair
        assert [(q.colour, q.depth) for q in by_bag.pairing.pairs] == [(i + 1, i) for i in range(n - 1)]
        by_bag.close()
        ds = RecordingDataset(tmp_path / name, config=RecordingConfig(time_source="header"))
        assert len(ds) == n and [f.meta["timestamp_ns"] for f in ds] == cap
        assert np.array_equal(ds[3].rgb, rig.colour[0].rgb)
        ds.close()
    p = pair_by_time([300, 100, 200], [101, 199, 302], tolerance_ns=5)  # unsorted (header) stamps
    assert [(q.colour, q.depth) for q in p.pairs] == [(1, 0), (2, 1), (0, 2)]


def _info_fields(w, hdr, k):
    K = k.K.reshape(-1)
    P = np.hstack([k.K, np.zeros((3, 1))]).reshape(-1)
    arrays = dict(d=np.zeros(5), k=K, r=np.eye(3).reshape(-1), p=P)
    if w.kind == "ros1":
        arrays = {n.upper(): v for n, v in arrays.items()}
    roi = w._t("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return dict(header=hdr, height=k.height, width=k.width, distortion_model="plumb_bob", binning_x=0, binning_y=0,
                roi=roi, **arrays)

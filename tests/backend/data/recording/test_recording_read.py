"""Recordings written with rosbags' writers (ROS 1, ROS 2 sqlite3, ROS 2 MCAP) from synthetic frames whose depth
and intrinsics are known, read back through `open_dataset` as RGBDFrames."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from backend.data import detect_format, open_dataset
from backend.data.recording import RecordingConfig, RecordingDataset
from tests.fixtures.recordings import aligned_recording, render_rig, stamps

KINDS = {"ros1": "rec.bag", "ros2": "rec_ros2", "mcap": "rec_mcap"}


@pytest.fixture(scope="module")
def rig():
    return render_rig(4)


def _units(depth_m: np.ndarray, scale: float = 0.001) -> np.ndarray:
    return np.round(depth_m.astype(np.float64) / scale).astype(np.int64)


@pytest.mark.parametrize("kind", list(KINDS))
def test_16uc1_round_trip_is_bit_exact_in_every_bag_kind(tmp_path, rig, kind):
    path = aligned_recording(tmp_path / KINDS[kind], rig, kind=kind)
    assert detect_format(path) == "recording"
    ds = open_dataset(path)
    assert isinstance(ds, RecordingDataset) and len(ds) == 4 and ds.plan.aligned
    for i in range(4):
        f = ds[i]
        assert np.array_equal(f.rgb, rig.colour[i].rgb)
        assert np.array_equal(_units(f.depth), _units(rig.colour[i].depth))  # the millimetres written
        assert f.intrinsics == rig.colour_k
        assert f.meta["colour_index"] == i and f.meta["timestamp_ns"] == stamps(4)[i]
    ds.close()
    if kind != "ros1":  # the storage file alone (a bare .db3 / .mcap) opens too
        bare = open_dataset(next(p for p in path.iterdir() if p.suffix in (".db3", ".mcap")))
        assert len(bare) == 4 and np.array_equal(bare[3].rgb, rig.colour[3].rgb)
        bare.close()


@pytest.mark.parametrize("kind", ["ros1", "mcap"])
def test_32fc1_round_trip_is_bit_exact(tmp_path, rig, kind):
    ds = open_dataset(aligned_recording(tmp_path / KINDS[kind], rig, kind=kind, depth_encoding="32FC1"))
    for i in (0, 3):
        assert np.array_equal(ds[i].depth, rig.colour[i].depth.astype(np.float32))
    ds.close()


def test_compressed_depth_png_round_trip_is_exact_in_millimetres(tmp_path, rig):
    ds = open_dataset(aligned_recording(tmp_path / "cd", rig, depth_encoding="compressedDepth"))
    assert ds.plan.depth_topic.endswith("/compressedDepth")
    assert np.array_equal(_units(ds[2].depth), _units(rig.colour[2].depth))
    ds.close()


def test_a_realsense_ros_driver_topic_set_chooses_colour_and_aligned_depth(tmp_path, rig):
    """realsense2_camera publishes colour (+ /compressed), infrared mono8, raw and aligned depth, and a 16UC1 png
    `compressed` twin of the depth: the colour camera and the aligned depth are chosen, nothing is ambiguous."""
    import cv2

    from backend.data.recording.writer import BagWriter

    w = BagWriter(tmp_path / "rs_driver", kind="ros2")
    for i, t in enumerate(stamps(2)):
        f = rig.colour[i]
        mm = np.round(f.depth * 1000).astype(np.uint16)
        w.camera_info("/camera/color/camera_info", t, rig.colour_k)
        w.camera_info("/camera/aligned_depth_to_color/camera_info", t, rig.colour_k)
        w.image("/camera/color/image_raw", t, f.rgb, "rgb8")
        w.compressed("/camera/color/image_raw/compressed", t, "rgb8; jpeg compressed bgr8",
                     cv2.imencode(".jpg", f.rgb[:, :, ::-1])[1].tobytes())
        w.image("/camera/infra1/image_rect_raw", t, f.rgb[:, :, 0], "mono8")
        w.image("/camera/depth/image_rect_raw", t, mm, "16UC1")
        w.image("/camera/aligned_depth_to_color/image_raw", t, mm, "16UC1")
        w.compressed("/camera/aligned_depth_to_color/image_raw/compressed", t, "16UC1; png compressed",
                     cv2.imencode(".png", mm)[1].tobytes())
    w.close()
    ds = open_dataset(tmp_path / "rs_driver")
    assert (ds.plan.colour_topic, ds.plan.depth_topic) == ("/camera/color/image_raw",
                                                           "/camera/aligned_depth_to_color/image_raw")
    assert ds.plan.aligned and np.array_equal(_units(ds[1].depth), _units(rig.colour[1].depth))
    ds.close()
    png = RecordingDataset(tmp_path / "rs_driver", config=RecordingConfig(
        depth_topic="/camera/aligned_depth_to_color/image_raw/compressed"))
    assert np.array_equal(_units(png[0].depth), _units(rig.colour[0].depth))
    png.close()


@pytest.mark.parametrize("enc", ["bgr8", "rgba8", "bgra8", "png"])
def test_colour_encodings_decode_to_the_same_rgb(tmp_path, rig, enc):
    ds = open_dataset(aligned_recording(tmp_path / ("c.bag" if enc == "png" else "c"), rig,
                                        kind="ros1" if enc == "png" else "ros2",
                                        colour_encoding=enc))
    assert np.array_equal(ds[1].rgb, rig.colour[1].rgb)
    ds.close()


def test_mono8_and_jpeg_colour(tmp_path, rig):
    ds = open_dataset(aligned_recording(tmp_path / "m", rig, colour_encoding="mono8"))
    f = ds[0]
    assert np.array_equal(f.rgb[..., 0], rig.colour[0].rgb[..., 1]) and np.array_equal(f.rgb[..., 0], f.rgb[..., 2])
    ds.close()
    ds = open_dataset(aligned_recording(tmp_path / "j", rig, colour_encoding="jpeg"))
    assert ds.plan.colour_topic.endswith("/compressed")
    err = np.abs(ds[0].rgb.astype(int) - rig.colour[0].rgb.astype(int))
    assert err.mean() < 4.0 and np.percentile(err, 99) < 40  # JPEG quality 95
    ds.close()


def test_opening_decodes_only_first_messages_and_a_frame_decodes_two(tmp_path, rig, monkeypatch):
    path = aligned_recording(tmp_path / "lazy.bag", rig, kind="ros1", times=stamps(4))
    calls = []
    real = AnyReader.deserialize
    monkeypatch.setattr(AnyReader, "deserialize", lambda self, raw, typ: calls.append(typ) or real(self, raw, typ))
    ds = open_dataset(path)
    n_topics = len(ds.source.topics)
    assert len(calls) <= n_topics + 2  # the first message of each topic (classification, CameraInfo)
    calls.clear()
    ds[3]
    assert sorted(calls) == ["sensor_msgs/msg/Image", "sensor_msgs/msg/Image"]
    ds.close()


def test_time_window_every_and_rate(tmp_path, rig):
    path = aligned_recording(tmp_path / "w", rig, times=stamps(4, period_ns=100_000_000))
    ds = RecordingDataset(path, config=RecordingConfig(start_s=0.05, end_s=0.35))
    assert [round(t, 3) for t in ds.timestamps()] == [0.1, 0.2, 0.3]
    ds.close()
    ds = RecordingDataset(path, config=RecordingConfig(every=2))
    assert [f.meta["colour_index"] for f in ds] == [0, 2]
    ds.close()
    ds = RecordingDataset(path, config=RecordingConfig(rate_hz=4.0))
    assert len(ds) == 2
    ds.close()
    with pytest.raises(ValueError, match="every"):
        RecordingConfig(every=0)
    assert RecordingConfig.from_dict(RecordingConfig(tolerance_ms=3.0).to_dict()) == RecordingConfig(tolerance_ms=3.0)

"""Each bad input the issue lists gives a DatasetError / CorruptFrameError naming the topic and message index;
an extract that meets one leaves nothing behind; the studio's dataset listing survives a corrupt bag."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from backend.api import Engine, EngineConfig
from backend.data import open_dataset
from backend.data.frame import CameraIntrinsics
from backend.data.recording.extract import extract
from backend.data.recording.writer import BagWriter, encode_compressed_depth, write_recording
from backend.errors import CorruptFrameError, DatasetError
from tests.fixtures.recordings import aligned_recording, render_rig, stamps

K = CameraIntrinsics(60.0, 60.0, 19.5, 14.5, 40, 30)
RGB = np.random.default_rng(0).integers(0, 255, (30, 40, 3), dtype=np.uint8)
DEPTH = np.full((30, 40), 0.8, np.float32)


@pytest.fixture(scope="module")
def rig():
    return render_rig(3, width=40, height=30)


def _bag(path, kind="ros2"):
    w = BagWriter(path, kind=kind)
    w.camera_info("/cam/color/camera_info", 0, K)
    w.camera_info("/cam/aligned_depth_to_color/camera_info", 0, K)
    return w


@pytest.mark.parametrize("kind,name", [("ros1", "t.bag"), ("mcap", "t_mcap")])
def test_a_truncated_bag_is_a_clear_error(tmp_path, rig, kind, name):
    path = aligned_recording(tmp_path / name, rig, kind=kind)
    f = path if kind == "ros1" else next(path.glob("*.mcap"))
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match="truncated or corrupt"):
        open_dataset(path)[0]


def test_a_corrupt_message_names_its_topic_and_index(tmp_path, rig):
    path = aligned_recording(tmp_path / "c.bag", rig, kind="ros1")
    ds = open_dataset(path)
    t = ds.source.times(ds.plan.colour_topic)[2]
    ds.close()
    raw = bytearray(path.read_bytes())  # break the colour message of frame 2: its length field points past the chunk
    from rosbags.rosbag1 import Reader

    with Reader(path) as r:
        conn = next(c for c in r.connections if c.topic == "/camera/color/image_raw")
        entry = next(e for e in r.indexes[conn.id] if e.time == t)
        chunk = r.chunks[entry.chunk_pos]
        datapos = chunk.datapos
    raw[datapos + entry.offset: datapos + entry.offset + 64] = b"\xff" * 64
    path.write_bytes(bytes(raw))
    ds = open_dataset(path)
    with pytest.raises(CorruptFrameError, match=r"message 2 of topic '/camera/color/image_raw'"):
        ds[2]
    assert ds[1].rgb.shape == (30, 40, 3)  # the others still read
    assert len(list(ds.iter_frames())) == 2 and ds.skipped[0][0] == "000002"
    ds.close()
    out = tmp_path / "datasets" / "c"
    with pytest.raises(CorruptFrameError, match="message 2"):
        extract(path, out)
    assert not out.exists() and list((tmp_path / "datasets").iterdir()) == []  # nothing half-written


def test_no_depth_and_no_colour(tmp_path):
    w = _bag(tmp_path / "colour_only")
    w.image("/cam/color/image_raw", 1, RGB, "rgb8")
    w.close()
    with pytest.raises(DatasetError, match="no depth image topic"):
        open_dataset(tmp_path / "colour_only")
    w = _bag(tmp_path / "depth_only")
    w.image("/cam/aligned_depth_to_color/image_raw", 1, (DEPTH * 1000).astype(np.uint16), "16UC1")
    w.close()
    with pytest.raises(DatasetError, match="no colour image topic"):
        open_dataset(tmp_path / "depth_only")


def test_mismatched_sizes_without_camera_info(tmp_path):
    write_recording(tmp_path / "m", [(1, RGB)], [(1, np.full((24, 32), 0.8, np.float32))], colour_k=K, depth_k=K,
                    camera_info=False)
    with pytest.raises(DatasetError, match=r"/camera/color/image_raw message 0 is 40x30 .* message 0 is 32x24.*no "
                                           r"CameraInfo"):
        open_dataset(tmp_path / "m")


def test_same_sizes_without_camera_info_open_with_assumed_intrinsics(tmp_path):
    write_recording(tmp_path / "n", [(1, RGB)], [(1, DEPTH)], colour_k=K, depth_k=K, camera_info=False)
    ds = open_dataset(tmp_path / "n")
    assert any("intrinsics assumed" in n for n in ds.plan.notes) and ds[0].depth.max() == pytest.approx(0.8)
    ds.close()


def test_an_unknown_encoding_names_topic_and_index(tmp_path):
    w = _bag(tmp_path / "yuv")
    for i in range(3):
        t = stamps(3)[i]
        if i == 1:
            w.raw_image("/cam/color/image_raw", t, bytes(40 * 30 * 2), width=40, height=30, encoding="yuv422", step=80)
        else:
            w.image("/cam/color/image_raw", t, RGB, "rgb8")
        w.image("/cam/aligned_depth_to_color/image_raw", t, (DEPTH * 1000).astype(np.uint16), "16UC1")
    w.close()
    ds = open_dataset(tmp_path / "yuv")
    ds[0]
    with pytest.raises(CorruptFrameError, match=r"/cam/color/image_raw message 1: image encoding 'yuv422' is not "
                                                r"supported"):
        ds[1]
    ds.close()


def test_an_unreadable_compressed_depth_header_names_topic_and_index(tmp_path):
    w = _bag(tmp_path / "rvl")
    for i in range(2):
        t = stamps(2)[i]
        w.image("/cam/color/image_raw", t, RGB, "rgb8")
        fmt, payload = encode_compressed_depth((DEPTH * 1000).astype(np.uint16))
        if i == 1:  # RVL-compressed: not supported
            fmt, payload = "16UC1; compressedDepth rvl", struct.pack("<iff", 2, 0, 0) + b"\x01\x02\x03" * 10
        w.compressed("/cam/aligned_depth_to_color/image_raw/compressedDepth", t, fmt, payload)
    w.close()
    ds = open_dataset(tmp_path / "rvl")
    with pytest.raises(CorruptFrameError, match=r"compressedDepth message 1: compressedDepth header"):
        ds[1]
    ds.close()


def test_ambiguous_topics_list_the_candidates(tmp_path):
    w = _bag(tmp_path / "two")
    for topic in ("/left/color/image_raw", "/right/color/image_raw"):
        w.image(topic, 1, RGB, "rgb8")
    w.image("/cam/aligned_depth_to_color/image_raw", 1, (DEPTH * 1000).astype(np.uint16), "16UC1")
    w.close()
    with pytest.raises(DatasetError, match=r"several colour streams: /left/color/image_raw, /right/color/image_raw"):
        open_dataset(tmp_path / "two")
    from backend.data.recording import RecordingConfig, RecordingDataset

    ds = RecordingDataset(tmp_path / "two", config=RecordingConfig(colour_topic="/right/color/image_raw"))
    assert len(ds) == 1
    ds.close()


def test_the_studio_lists_good_and_corrupt_bags_without_failing(tmp_path, rig):
    data = tmp_path / "data"
    aligned_recording(data / "robot" / "good.bag", rig, kind="ros1")
    aligned_recording(data / "robot" / "ros2bag", rig, kind="ros2")
    (data / "robot" / "broken.bag").write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 100)
    eng = Engine(EngineConfig(data_root=data, workspace=tmp_path / "ws", models=("random:sam-tiny",)))
    try:
        infos = {i.name: (i.fmt, i.frames) for i in eng.list_datasets()}
        assert infos == {"robot/broken.bag": ("recording", 0), "robot/good.bag": ("recording", 3),
                         "robot/ros2bag": ("recording", 3)}
        with pytest.raises(DatasetError, match="truncated or corrupt"):
            eng.open_dataset("robot/broken.bag")
    finally:
        eng.close()

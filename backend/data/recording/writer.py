"""Write camera streams as a ROS 1 bag, a ROS 2 bag (sqlite3 or MCAP) or a RealSense-style bag, with `rosbags`.

The reader (`backend.data.recording.source`) is what users need; this writer makes recordings whose content is
known exactly (tests, `bench/bench_recording.py`, demos). `BagWriter` writes single messages (so a test can
write a deliberately bad one); `write_recording` writes a whole colour + depth recording from arrays.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from backend.data.frame import CameraIntrinsics

__all__ = ["BagKind", "BagWriter", "write_recording", "encode_compressed_depth", "REALSENSE_TOPICS"]

BagKind = Literal["ros1", "ros2", "mcap"]

REALSENSE_TOPICS = {
    "depth": "/device_0/sensor_0/Depth_0/image/data",
    "depth_info": "/device_0/sensor_0/Depth_0/info/camera_info",
    "depth_tf": "/device_0/sensor_0/Depth_0/tf/0",
    "depth_units": "/device_0/sensor_0/option/Depth Units/value",
    "colour": "/device_0/sensor_1/Color_0/image/data",
    "colour_info": "/device_0/sensor_1/Color_0/info/camera_info",
    "colour_tf": "/device_0/sensor_1/Color_0/tf/0",
    "infrared": "/device_0/sensor_0/Infrared_1/image/data",
}

_TYPES = {
    "image": "sensor_msgs/msg/Image", "compressed": "sensor_msgs/msg/CompressedImage",
    "info": "sensor_msgs/msg/CameraInfo", "tf": "tf2_msgs/msg/TFMessage", "float32": "std_msgs/msg/Float32",
    "transform": "geometry_msgs/msg/Transform",
}


def encode_compressed_depth(depth: np.ndarray, *, encoding: str = "16UC1", depth_max: float = 10.0,
                            depth_quantization: float = 100.0) -> tuple[str, bytes]:
    """Encode depth as image_transport's `compressedDepth` (12-byte ConfigHeader, then a 16-bit PNG).

    Args:
        depth: uint16[H, W] millimetres for "16UC1"; float32[H, W] metres for "32FC1" (stored as quantised
            inverse depth, as compressed_depth_image_transport does).
    Returns:
        (the message's `format` string, its `data` bytes).
    """
    if encoding == "16UC1":
        png = np.asarray(depth, np.uint16)
        params = (0.0, 0.0)
    else:
        z = np.asarray(depth, np.float32)
        a = depth_quantization
        b = -a / depth_max
        inv = np.where(z > 0, a / np.maximum(z, 1e-6) + b, 0.0)
        png = np.clip(np.round(inv), 0, 65535).astype(np.uint16)
        params = (float(a), float(b))
    ok, buf = cv2.imencode(".png", png)
    assert ok
    header = struct.pack("<iff", 1, *params)  # compressionFormat PNG = 1
    return f"{encoding}; compressedDepth png", header + buf.tobytes()


class BagWriter:
    """A bag being written: add messages by kind; `close()` (or the context manager) finishes the file.

    Args:
        path: a `.bag` file (ros1) or a bag folder to create (ros2 / mcap; it must not exist).
        kind: "ros1", "ros2" (sqlite3 `.db3`) or "mcap" (ROS 2 MCAP storage).
    """

    def __init__(self, path: str | Path, *, kind: BagKind = "ros2") -> None:
        self.path, self.kind = Path(path), kind
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if kind == "ros1":
            self.store = get_typestore(Stores.ROS1_NOETIC)
            if _TYPES["tf"] not in self.store.types:  # noetic's store has no tf2_msgs: add its one-line definition
                self.store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", _TYPES["tf"]))
            self._w: Any = Writer1(self.path)
        elif kind in ("ros2", "mcap"):
            self.store = get_typestore(Stores.ROS2_HUMBLE)
            plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
            self._w = Writer2(self.path, version=9, storage_plugin=plugin)
        else:
            raise ValueError(f"BagWriter.kind must be ros1, ros2 or mcap, got {kind!r}")
        self._w.open()
        self._conns: dict[str, Any] = {}
        self._seq = 0

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._w.close()

    # -- message building ---------------------------------------------------------------------------------
    def _t(self, name: str):
        return self.store.types[name]

    def header(self, t_ns: int, frame_id: str):
        stamp = self._t("builtin_interfaces/msg/Time")(sec=int(t_ns // 10**9), nanosec=int(t_ns % 10**9))
        if self.kind == "ros1":
            self._seq += 1
            return self._t("std_msgs/msg/Header")(seq=self._seq, stamp=stamp, frame_id=frame_id)
        return self._t("std_msgs/msg/Header")(stamp=stamp, frame_id=frame_id)

    def write(self, topic: str, msg: Any, t_ns: int) -> None:
        """Serialise and write one message on `topic` at bag time `t_ns` (nanoseconds)."""
        msgtype = msg.__msgtype__
        if topic not in self._conns:
            self._conns[topic] = self._w.add_connection(topic, msgtype, typestore=self.store)
        ser = self.store.serialize_ros1 if self.kind == "ros1" else self.store.serialize_cdr
        data = ser(msg, msgtype)
        self._w.write(self._conns[topic], int(t_ns), data)

    def raw_image(self, topic: str, t_ns: int, data: bytes, *, width: int, height: int, encoding: str, step: int,
                  frame_id: str = "camera", bigendian: bool = False) -> None:
        """A `sensor_msgs/Image` with the given bytes as they are (for deliberately odd messages)."""
        msg = self._t(_TYPES["image"])(header=self.header(t_ns, frame_id), height=int(height), width=int(width),
                                       encoding=encoding, is_bigendian=int(bigendian), step=int(step),
                                       data=np.frombuffer(bytes(data), np.uint8))
        self.write(topic, msg, t_ns)

    def image(self, topic: str, t_ns: int, img: np.ndarray, encoding: str, *, frame_id: str = "camera") -> None:
        """A `sensor_msgs/Image` from an array: rgb8/bgr8 HxWx3, rgba8/bgra8 HxWx4, mono8, 16UC1, 32FC1 HxW."""
        img = np.ascontiguousarray(img)
        h, w = img.shape[:2]
        self.raw_image(topic, t_ns, img.tobytes(), width=w, height=h, encoding=encoding,
                       step=img.strides[0], frame_id=frame_id)

    def compressed(self, topic: str, t_ns: int, fmt: str, data: bytes, *, frame_id: str = "camera") -> None:
        """A `sensor_msgs/CompressedImage` with `format` and bytes as given."""
        msg = self._t(_TYPES["compressed"])(header=self.header(t_ns, frame_id), format=fmt,
                                            data=np.frombuffer(bytes(data), np.uint8))
        self.write(topic, msg, t_ns)

    def camera_info(self, topic: str, t_ns: int, k: CameraIntrinsics, *, frame_id: str = "camera") -> None:
        """A `sensor_msgs/CameraInfo` of a pinhole camera without distortion."""
        K = k.K.reshape(-1)
        P = np.hstack([k.K, np.zeros((3, 1))]).reshape(-1)
        fields = dict(header=self.header(t_ns, frame_id), height=k.height, width=k.width, distortion_model="plumb_bob",
                      binning_x=0, binning_y=0,
                      roi=self._t("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0, width=0,
                                                                      do_rectify=False))
        arrays = dict(d=np.zeros(5), k=K, r=np.eye(3).reshape(-1), p=P)
        if self.kind == "ros1":
            arrays = {n.upper(): v for n, v in arrays.items()}
        self.write(topic, self._t(_TYPES["info"])(**fields, **arrays), t_ns)

    def _transform(self, T: np.ndarray):
        from scipy.spatial.transform import Rotation

        T = np.asarray(T, np.float64)
        x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
        return self._t(_TYPES["transform"])(
            translation=self._t("geometry_msgs/msg/Vector3")(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
            rotation=self._t("geometry_msgs/msg/Quaternion")(x=float(x), y=float(y), z=float(z), w=float(w)))

    def tf_static(self, t_ns: int, parent: str, child: str, T_parent_child: np.ndarray) -> None:
        """One `/tf_static` transform: the pose of `child` in `parent` (maps child coordinates to parent's)."""
        ts = self._t("geometry_msgs/msg/TransformStamped")(header=self.header(t_ns, parent), child_frame_id=child,
                                                           transform=self._transform(T_parent_child))
        self.write("/tf_static", self._t(_TYPES["tf"])(transforms=[ts]), t_ns)

    def transform(self, topic: str, t_ns: int, T: np.ndarray) -> None:
        """A bare `geometry_msgs/Transform` (how RealSense recordings store stream extrinsics)."""
        self.write(topic, self._transform(T), t_ns)

    def float32(self, topic: str, t_ns: int, value: float) -> None:
        self.write(topic, self._t(_TYPES["float32"])(data=float(value)), t_ns)


def _colour(w: BagWriter, topic: str, t: int, rgb: np.ndarray, encoding: str, frame_id: str) -> None:
    if encoding in ("jpeg", "png"):
        ok, buf = cv2.imencode("." + ("jpg" if encoding == "jpeg" else "png"), rgb[:, :, ::-1],
                               [cv2.IMWRITE_JPEG_QUALITY, 95] if encoding == "jpeg" else [])
        assert ok
        w.compressed(topic + "/compressed", t, f"rgb8; {encoding} compressed bgr8", buf.tobytes(), frame_id=frame_id)
        return
    img = {"rgb8": rgb, "bgr8": rgb[:, :, ::-1],
           "rgba8": np.dstack([rgb, np.full(rgb.shape[:2], 255, np.uint8)]),
           "bgra8": np.dstack([rgb[:, :, ::-1], np.full(rgb.shape[:2], 255, np.uint8)]),
           "mono8": rgb[:, :, 1]}[encoding]
    w.image(topic, t, img, encoding, frame_id=frame_id)


def _depth(w: BagWriter, topic: str, t: int, depth_m: np.ndarray, encoding: str, scale: float, frame_id: str) -> None:
    units = np.round(np.asarray(depth_m, np.float64) / scale)
    if encoding == "32FC1":
        w.image(topic, t, np.asarray(depth_m, np.float32), "32FC1", frame_id=frame_id)
    elif encoding == "16UC1":
        w.image(topic, t, np.clip(units, 0, 65535).astype(np.uint16), "16UC1", frame_id=frame_id)
    elif encoding == "compressedDepth":
        fmt, data = encode_compressed_depth(np.clip(units, 0, 65535).astype(np.uint16))
        w.compressed(topic + "/compressedDepth", t, fmt, data, frame_id=frame_id)
    else:
        raise ValueError(f"depth encoding must be 16UC1, 32FC1 or compressedDepth, got {encoding!r}")


def write_recording(
    path: str | Path,
    colour: Sequence[tuple[int, np.ndarray]],
    depth: Sequence[tuple[int, np.ndarray]],
    *,
    colour_k: CameraIntrinsics,
    depth_k: CameraIntrinsics,
    kind: BagKind = "ros2",
    colour_encoding: str = "rgb8",
    depth_encoding: str = "16UC1",
    depth_scale: float = 0.001,
    T_colour_depth: np.ndarray | None = None,
    layout: Literal["ros", "realsense"] = "ros",
    colour_topic: str = "/camera/color/image_raw",
    depth_topic: str = "/camera/depth/image_rect_raw",
    camera_info: bool = True,
) -> Path:
    """Write a colour + depth recording.

    Args:
        path: `.bag` file (ros1) or bag folder (ros2, mcap); must not exist.
        colour: (bag time in ns, uint8[H, W, 3] RGB) per colour frame.
        depth: (bag time in ns, float32[H', W'] metres, 0 = missing) per depth frame.
        colour_k, depth_k: intrinsics of each stream (pixels).
        colour_encoding: rgb8 / bgr8 / rgba8 / bgra8 / mono8, or jpeg / png (CompressedImage on `<topic>/compressed`).
        depth_encoding: 16UC1 (units of `depth_scale` metres), 32FC1 (metres), compressedDepth (png on
            `<topic>/compressedDepth`).
        T_colour_depth: 4x4 transform of depth-camera points into the colour camera (metres); written as
            `/tf_static` (ros layout) or as per-stream extrinsics (realsense layout). None writes none.
        layout: "ros" topic names, or the RealSense Viewer tree (`/device_0/sensor_*/...`, `Depth Units`).
        camera_info: write a CameraInfo beside each image stream (at each image's time).
    """
    rs = layout == "realsense"
    if rs:
        colour_topic, depth_topic = REALSENSE_TOPICS["colour"], REALSENSE_TOPICS["depth"]
        cinfo, dinfo = REALSENSE_TOPICS["colour_info"], REALSENSE_TOPICS["depth_info"]
    else:
        cinfo = colour_topic.rsplit("/", 1)[0] + "/camera_info"
        dinfo = depth_topic.rsplit("/", 1)[0] + "/camera_info"
    # RealSense recordings are read by topic, not frame id: the same (empty) frame id for both tests exactly that
    cframe, dframe = ("", "") if rs else ("camera_color_optical_frame", "camera_depth_optical_frame")
    t0 = min([t for t, _ in colour] + [t for t, _ in depth])
    with BagWriter(path, kind=kind) as w:
        if rs:
            w.float32(REALSENSE_TOPICS["depth_units"], t0, depth_scale)
            if T_colour_depth is not None:  # each stream's pose in the reference (depth) stream
                w.transform(REALSENSE_TOPICS["depth_tf"], t0, np.eye(4))
                w.transform(REALSENSE_TOPICS["colour_tf"], t0, np.linalg.inv(T_colour_depth))
        elif T_colour_depth is not None:
            w.tf_static(t0, cframe, dframe, T_colour_depth)
        msgs = [(t, 0, a) for t, a in colour] + [(t, 1, a) for t, a in depth]
        for t, which, arr in sorted(msgs, key=lambda m: (m[0], m[1])):
            if which == 0:
                if rs:  # a D4xx recording also holds its infrared imager (mono8): it must not pass for colour
                    w.image(REALSENSE_TOPICS["infrared"], t, arr[:, :, 1], "mono8", frame_id=cframe)
                if camera_info:
                    w.camera_info(cinfo, t, colour_k, frame_id=cframe)
                _colour(w, colour_topic, t, arr, colour_encoding, cframe)
            else:
                if camera_info:
                    w.camera_info(dinfo, t, depth_k, frame_id=dframe)
                _depth(w, depth_topic, t, arr, depth_encoding, depth_scale, dframe)
    return Path(path)

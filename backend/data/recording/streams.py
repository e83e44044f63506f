"""Find the colour and depth streams of a bag, their CameraInfo, depth units and the depth->colour extrinsic.

Two topic layouts are recognised:
- ROS camera drivers: `sensor_msgs/Image` / `CompressedImage` topics (colour by encoding: rgb8 / bgr8 / rgba8 /
  bgra8 / mono8 / jpeg / png; depth: 16UC1 / 32FC1 / compressedDepth), `camera_info` beside each image topic
  (`/camera/color/image_raw` -> `/camera/color/camera_info`), and `/tf_static` between the images' frame ids.
- RealSense Viewer (librealsense's rosbag format): `/device_0/sensor_<s>/<Stream>_<i>/image/data`, the
  `.../info/camera_info` beside it, `/device_0/sensor_<s>/option/Depth Units/value` and per-stream extrinsics
  `.../<Stream>_<i>/tf/<ref>` (each stream's pose in the reference stream).
Only the first message of each candidate topic is decoded.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from backend.data.frame import CameraIntrinsics
from backend.data.recording.config import RecordingConfig
from backend.data.recording.decode import decode_colour, decode_depth, intrinsics_from_info, is_compressed_depth
from backend.data.recording.source import BagSource
from backend.errors import DatasetError

__all__ = ["StreamPlan", "plan_streams", "image_topics"]

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
INFO = "sensor_msgs/msg/CameraInfo"
TF = "tf2_msgs/msg/TFMessage"
_RS = re.compile(r"^/device_(\d+)/sensor_(\d+)/(Color|Depth)_(\d+)/image/data$")
_DEPTH_ENC = ("16UC1", "mono16", "32FC1")
_INFRARED = re.compile(r"infra|/ir[0-9]?(/|_|$)", re.IGNORECASE)


@dataclass(frozen=True)
class StreamPlan:
    """How a recording will be read.

    Args:
        colour_topic, depth_topic: the image topics.
        colour_info, depth_info: their CameraInfo topics (None when the bag has none).
        colour_k, depth_k: intrinsics (pixels) of each stream.
        depth_scale: metres per integer depth unit; depth_scale_source says where it came from.
        aligned: depth is already in the colour camera (no registration).
        T_colour_depth: 4x4 depth-camera -> colour-camera transform (metres); extrinsic_source says from where.
        realsense: the bag uses the RealSense Viewer topic tree.
        notes: what is missing or assumed, for `inspect` and logs.
    """

    colour_topic: str
    depth_topic: str
    colour_info: str | None
    depth_info: str | None
    colour_k: CameraIntrinsics
    depth_k: CameraIntrinsics
    depth_scale: float
    depth_scale_source: str
    aligned: bool
    T_colour_depth: np.ndarray
    extrinsic_source: str
    realsense: bool
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"colour_topic": self.colour_topic, "depth_topic": self.depth_topic, "colour_info": self.colour_info,
                "depth_info": self.depth_info, "colour_intrinsics": self.colour_k.to_dict(),
                "depth_intrinsics": self.depth_k.to_dict(), "depth_scale": self.depth_scale,
                "depth_scale_source": self.depth_scale_source, "aligned": self.aligned,
                "T_colour_depth": np.asarray(self.T_colour_depth).tolist(), "extrinsic_source": self.extrinsic_source,
                "realsense": self.realsense, "notes": list(self.notes)}


def image_topics(src: BagSource) -> tuple[list[str], list[str]]:
    """(colour topics, depth topics) of the bag, classified by message type and the first message's encoding."""
    colour, depth = [], []
    for name, topic in src.topics.items():
        if topic.msgtype not in (IMAGE, COMPRESSED) or topic.count == 0:
            continue
        msg = src.read(name, 0)[1]
        if topic.msgtype == COMPRESSED:  # compressedDepth, or a plain 16-bit png of depth ("16UC1; png compressed")
            enc = str(msg.format).split(";")[0].strip()
            (depth if is_compressed_depth(msg) or enc in _DEPTH_ENC else colour).append(name)
        elif str(msg.encoding) in _DEPTH_ENC:
            depth.append(name)
        else:
            colour.append(name)  # unknown encodings land here and fail, naming the encoding, when read
    return colour, depth


def _transport_base(topic: str) -> str:
    return re.sub(r"/(compressed|compressedDepth|theora)$", "", topic)


def _choose(kind: str, cands: list[str], given: str | None, src: BagSource) -> str:
    if given is not None:
        if given not in cands:
            raise DatasetError(f"recording {src.path}: {given!r} is not a {kind} image topic; {kind} topics: "
                               f"{', '.join(cands) or 'none'}")
        return given
    if not cands:
        other = "depth" if kind == "colour" else "colour"
        raise DatasetError(f"recording {src.path} has no {kind} image topic (sensor_msgs/Image or CompressedImage); "
                           f"RepSAM needs colour and depth (this bag has {other} only, or neither). Topics: "
                           f"{', '.join(src.topics) or 'none'}")
    bases: dict[str, str] = {}
    for c in sorted(cands, key=lambda t: (t != _transport_base(t), t)):  # raw transport first
        bases.setdefault(_transport_base(c), c)
    uniq = list(bases.values())
    if len(uniq) > 1 and kind == "depth":
        aligned = [c for c in uniq if "aligned" in c]
        if len(aligned) == 1:
            return aligned[0]
    if len(uniq) > 1 and kind == "colour":  # infrared imagers publish mono8 too: a colour camera beats them
        visible = [c for c in uniq if not _INFRARED.search(c)]
        if len(visible) == 1:
            return visible[0]
    if len(uniq) > 1:
        raise DatasetError(f"recording {src.path} has several {kind} streams: {', '.join(uniq)}; choose one with "
                           f"--{kind}-topic (or {kind}_topic= in RecordingConfig)")
    return uniq[0]


def _info_topic(src: BagSource, image_topic: str, frame_id: str) -> str | None:
    base = _transport_base(image_topic)
    guesses = [base.rsplit("/", 1)[0] + "/camera_info"]
    if base.endswith("/image/data"):
        guesses.insert(0, base[: -len("/image/data")] + "/info/camera_info")
    for g in guesses:
        if g in src.topics and src.topics[g].msgtype == INFO:
            return g
    for name, t in src.topics.items():  # a CameraInfo of the same frame id
        if t.msgtype == INFO and t.count and str(src.read(name, 0)[1].header.frame_id) == frame_id:
            return name
    return None


def _quat_matrix(tr: Any) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    q, p = tr.rotation, tr.translation
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    T[:3, 3] = [p.x, p.y, p.z]
    return T


def _tf_static(src: BagSource, colour_frame: str, depth_frame: str) -> np.ndarray | None:
    """T_colour_depth from the `/tf_static` tree, or None when no chain links the two frames."""
    edges: dict[str, list[tuple[str, np.ndarray]]] = {}
    for name, t in src.topics.items():
        if t.msgtype != TF or "static" not in name:
            continue
        for i in range(t.count):
            for ts in src.read(name, i)[1].transforms:
                parent, child = str(ts.header.frame_id).lstrip("/"), str(ts.child_frame_id).lstrip("/")
                T = _quat_matrix(ts.transform)  # child -> parent
                edges.setdefault(parent, []).append((child, T))
                edges.setdefault(child, []).append((parent, np.linalg.inv(T)))
    start, goal = colour_frame.lstrip("/"), depth_frame.lstrip("/")
    todo, seen = [(start, np.eye(4))], {start}  # T maps frame -> colour
    while todo:
        frame, T_c_f = todo.pop()
        if frame == goal:
            return T_c_f
        for nxt, T_f_n in edges.get(frame, []):
            if nxt not in seen:
                seen.add(nxt)
                todo.append((nxt, T_c_f @ T_f_n))
    return None


def _realsense_extrinsic(src: BagSource, colour_topic: str, depth_topic: str) -> np.ndarray | None:
    Ts = []
    for topic in (colour_topic, depth_topic):
        stream = topic[: -len("/image/data")]
        tf_topics = sorted(n for n in src.topics if n.startswith(stream + "/tf/"))
        if not tf_topics:
            return None
        Ts.append(_quat_matrix(src.read(tf_topics[0], 0)[1]))  # stream -> reference
    T_ref_colour, T_ref_depth = Ts
    return np.linalg.inv(T_ref_colour) @ T_ref_depth


def _size(msg: Any, where: str, *, depth: bool) -> tuple[int, int]:
    if hasattr(msg, "width"):
        return int(msg.width), int(msg.height)
    arr = decode_depth(msg, where) if depth else decode_colour(msg, where)
    return arr.shape[1], arr.shape[0]


def plan_streams(src: BagSource, config: RecordingConfig | None = None) -> StreamPlan:
    """Choose the streams of a recording and everything needed to turn a pair into an `RGBDFrame`."""
    cfg = config or RecordingConfig()
    colour_c, depth_c = image_topics(src)
    colour = _choose("colour", colour_c, cfg.colour_topic, src)
    depth = _choose("depth", depth_c, cfg.depth_topic, src)
    rs = bool(_RS.match(colour) and _RS.match(depth))
    c0, d0 = src.read(colour, 0)[1], src.read(depth, 0)[1]
    cframe, dframe = str(c0.header.frame_id), str(d0.header.frame_id)
    notes: list[str] = []
    same_camera = False  # no CameraInfo to tell the cameras apart: depth is taken as aligned
    cw, ch = _size(c0, f"{colour} message 0", depth=False)
    dw, dh = _size(d0, f"{depth} message 0", depth=True)
    cinfo, dinfo = _info_topic(src, colour, cframe), _info_topic(src, depth, dframe)
    ck = intrinsics_from_info(src.read_first(cinfo), f"{cinfo} message 0") if cinfo else None
    dk = intrinsics_from_info(src.read_first(dinfo), f"{dinfo} message 0") if dinfo else None
    if ck is None and dk is None:
        if (cw, ch) != (dw, dh):
            raise DatasetError(f"recording {src.path}: colour {colour} message 0 is {cw}x{ch} and depth {depth} "
                               f"message 0 is {dw}x{dh}, and the bag has no CameraInfo for either, so depth can't be "
                               "registered to colour; record the camera_info topics too")
        f = 0.5 * cw / np.tan(np.radians(30.0))
        ck = CameraIntrinsics(f, f, (cw - 1) / 2, (ch - 1) / 2, cw, ch)
        same_camera = True
        notes.append("no CameraInfo: intrinsics assumed (60 deg horizontal field of view); point clouds are "
                     "only roughly to scale")
    if ck is None:
        if (cw, ch) != (dw, dh):
            raise DatasetError(f"recording {src.path}: colour {colour} ({cw}x{ch}) has no CameraInfo and its size "
                               f"differs from depth {depth} message 0 ({dw}x{dh}); record the colour camera_info")
        ck, same_camera = dk, True
        notes.append(f"no colour CameraInfo: the depth camera's ({dinfo}) is used")
    if dk is None:
        if (cw, ch) != (dw, dh):
            raise DatasetError(f"recording {src.path}: depth {depth} message 0 ({dw}x{dh}) has no CameraInfo and its "
                               f"size differs from colour {colour} ({cw}x{ch}); record the depth camera_info")
        dk, same_camera = ck, True
        notes.append("no depth CameraInfo: depth taken as aligned to colour")
    if (ck.width, ck.height) != (cw, ch):
        raise DatasetError(f"recording {src.path}: CameraInfo {cinfo} is {ck.width}x{ck.height} but {colour} message 0 "
                           f"is {cw}x{ch}")
    if (dk.width, dk.height) != (dw, dh):
        raise DatasetError(f"recording {src.path}: CameraInfo {dinfo} is {dk.width}x{dk.height} but {depth} message 0 "
                           f"is {dw}x{dh}")
    # depth units
    scale, scale_src = 0.001, "default (millimetres)"
    if rs:
        sensor = depth.split("/")[2]
        units_topic = f"/device_0/{sensor}/option/Depth Units/value"
        msg = src.read_first(units_topic)
        if msg is not None:
            scale, scale_src = float(msg.data), units_topic
    if cfg.depth_scale is not None:
        scale, scale_src = float(cfg.depth_scale), "configured"
    # alignment and extrinsic
    if rs:  # RealSense bags say nothing by frame id: aligned only when the depth stream is the colour camera
        T_rs = _realsense_extrinsic(src, colour, depth)
        identity = T_rs is None or np.allclose(T_rs, np.eye(4))
        aligned = same_camera or "aligned" in depth.lower() or (dk == ck and identity)
    else:
        aligned = same_camera or "aligned" in depth or (dframe == cframe and dframe != "")
    T, t_src = None, "none needed (aligned)"
    if not aligned or cfg.register:
        T = _realsense_extrinsic(src, colour, depth) if rs else _tf_static(src, cframe, dframe)
        t_src = ("RealSense stream extrinsics" if rs else f"/tf_static {dframe} -> {cframe}") if T is not None else ""
        if T is None:
            T, t_src = np.eye(4), "assumed identity"
            notes.append(f"no extrinsic between {dframe!r} and {cframe!r} (no /tf_static chain): identity assumed")
    if cfg.register is not None:
        aligned = not cfg.register
    if T is None:
        T = np.eye(4)
    return StreamPlan(colour, depth, cinfo, dinfo, ck, dk, scale, scale_src, aligned, T, t_src, rs, notes)

"""Decode ROS image messages into arrays: colour as RGB uint8, depth in metres (0 = missing), CameraInfo as K.

Every error names the topic and the message index (`where`, e.g. "/camera/color/image_raw message 12") and
what the reader supports, as a `CorruptFrameError`.
"""

from __future__ import annotations

import struct
from typing import Any

import cv2
import numpy as np

from backend.data.frame import CameraIntrinsics
from backend.errors import CorruptFrameError

__all__ = ["COLOUR_ENCODINGS", "DEPTH_ENCODINGS", "decode_colour", "decode_depth", "intrinsics_from_info",
           "is_compressed_depth"]

COLOUR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")
_RAW = {"rgb8": (np.uint8, 3), "bgr8": (np.uint8, 3), "rgba8": (np.uint8, 4), "bgra8": (np.uint8, 4),
        "mono8": (np.uint8, 1), "8UC1": (np.uint8, 1), "8UC3": (np.uint8, 3), "16UC1": (np.uint16, 1),
        "mono16": (np.uint16, 1), "32FC1": (np.float32, 1)}


def is_compressed_depth(msg: Any) -> bool:
    return "compresseddepth" in str(getattr(msg, "format", "")).lower().replace(" ", "")


def _raw_array(msg: Any, where: str) -> np.ndarray:
    enc = str(msg.encoding)
    if enc not in _RAW:
        raise CorruptFrameError(f"{where}: image encoding {enc!r} is not supported; colour must be one of "
                                f"{', '.join(COLOUR_ENCODINGS)} (or a jpeg/png CompressedImage), depth one of "
                                f"{', '.join(DEPTH_ENCODINGS)} (or compressedDepth png)")
    dtype, ch = _RAW[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row = w * ch * np.dtype(dtype).itemsize
    data = np.asarray(msg.data, np.uint8)
    if h <= 0 or w <= 0 or step < row or data.size < step * (h - 1) + row:
        raise CorruptFrameError(f"{where}: {enc} image says {w}x{h} (step {step}) but holds {data.size} bytes; "
                                "the message is truncated or its header is wrong")
    rows = np.lib.stride_tricks.as_strided(data, shape=(h, row), strides=(step, 1))
    dt = np.dtype(dtype).newbyteorder(">" if int(msg.is_bigendian) else "<")
    arr = np.ascontiguousarray(rows).view(dt).astype(np.dtype(dtype).newbyteorder("="))
    return arr.reshape(h, w, ch) if ch > 1 else arr.reshape(h, w)


def decode_colour(msg: Any, where: str) -> np.ndarray:
    """A colour message (`Image` rgb8/bgr8/rgba8/bgra8/mono8 or `CompressedImage` jpeg/png) as uint8[H, W, 3] RGB."""
    if hasattr(msg, "format"):  # CompressedImage: cv2 decodes to BGR
        img = cv2.imdecode(np.asarray(msg.data, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise CorruptFrameError(f"{where}: compressed colour image (format {msg.format!r}) could not be decoded; "
                                    "only jpeg and png are supported")
        return np.ascontiguousarray(img[:, :, ::-1])
    arr = _raw_array(msg, where)
    enc = str(msg.encoding)
    if arr.dtype != np.uint8:
        raise CorruptFrameError(f"{where}: {enc} is a depth encoding, not colour; choose the colour topic")
    if arr.ndim == 2:
        return np.repeat(arr[:, :, None], 3, axis=2)
    if enc.startswith("bgr"):
        arr = arr[:, :, 2::-1]
    return np.ascontiguousarray(arr[:, :, :3])


def _compressed_depth(msg: Any, where: str, scale: float) -> np.ndarray:
    data = bytes(np.asarray(msg.data, np.uint8))
    fmt = str(msg.format)
    enc = fmt.split(";")[0].strip()
    if len(data) < 12:
        raise CorruptFrameError(f"{where}: compressedDepth message of {len(data)} bytes has no 12-byte header")
    kind, qa, qb = struct.unpack("<iff", data[:12])
    png = data[12:]
    if kind == 1 or "png" in fmt.lower():
        img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    else:
        img = None
    if img is None or img.dtype != np.uint16 or img.ndim != 2:
        raise CorruptFrameError(f"{where}: compressedDepth header (format {fmt!r}, compression {kind}) could not be "
                                "read as a 16-bit PNG; only compressedDepth png (16UC1 or 32FC1 inverse depth) is "
                                "supported, not RVL")
    if enc in ("16UC1", "mono16"):
        return img.astype(np.float32) * np.float32(scale)
    if enc == "32FC1":
        v = img.astype(np.float64)
        with np.errstate(divide="ignore"):
            z = np.where(v > 0, qa / (v - qb), 0.0)
        return z.astype(np.float32)
    raise CorruptFrameError(f"{where}: compressedDepth of encoding {enc!r}; expected 16UC1 or 32FC1")


def decode_depth(msg: Any, where: str, *, scale: float = 0.001) -> np.ndarray:
    """A depth message as float32[H, W] metres, 0 = missing.

    Args:
        msg: `Image` 16UC1 / mono16 (units of `scale` metres), 32FC1 (metres; NaN/Inf -> 0), or `CompressedImage`
            compressedDepth png, or a plain `compressed` 16UC1 png.
        scale: metres per unit of integer depth (0.001 = millimetres; RealSense's `Depth Units`).
    """
    if hasattr(msg, "format"):
        enc = str(msg.format).split(";")[0].strip()
        if is_compressed_depth(msg):
            depth = _compressed_depth(msg, where, scale)
        elif enc in ("16UC1", "mono16"):  # image_transport's plain `compressed` png of 16-bit depth
            img = cv2.imdecode(np.asarray(msg.data, np.uint8), cv2.IMREAD_UNCHANGED)
            if img is None or img.dtype != np.uint16 or img.ndim != 2:
                raise CorruptFrameError(f"{where}: CompressedImage {msg.format!r} is not a 16-bit single-channel png")
            depth = img.astype(np.float32) * np.float32(scale)
        else:
            raise CorruptFrameError(f"{where}: CompressedImage {msg.format!r} is not depth; depth must be an Image "
                                    f"({', '.join(DEPTH_ENCODINGS)}), compressedDepth png or a 16UC1 png")
    else:
        arr = _raw_array(msg, where)
        if arr.dtype == np.uint8:
            raise CorruptFrameError(f"{where}: {msg.encoding} is a colour encoding, not depth; choose the depth topic")
        depth = arr.astype(np.float32) * np.float32(scale) if arr.dtype == np.uint16 else arr.astype(np.float32)
    depth[~np.isfinite(depth)] = 0.0
    depth[depth < 0] = 0.0
    return depth


def intrinsics_from_info(msg: Any, where: str) -> CameraIntrinsics:
    """Pinhole intrinsics from a `sensor_msgs/CameraInfo` (ROS 1 `K` or ROS 2 `k`). Distortion is not applied."""
    K = np.asarray(getattr(msg, "k", None) if hasattr(msg, "k") else msg.K, np.float64)
    try:
        return CameraIntrinsics.from_matrix(K, int(msg.width), int(msg.height))
    except ValueError as e:
        raise CorruptFrameError(f"{where}: CameraInfo is not a usable pinhole camera ({e})") from None

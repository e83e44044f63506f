"""Reading (and, for fixtures and exports, atomically writing) the file types the dataset loaders meet.

Every reader raises `CorruptFrameError` naming the file and what was wrong with it (missing, empty, not
decodable, wrong shape), so a dataset can report and skip the frame. Images are returned unchanged (16-bit
PNGs stay uint16); conversion to metres / RGB happens in the helpers that say so.

OpenCV 5 has no EXR codec, so EXR goes through the `OpenEXR` package.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from backend.atomic import atomic_path, atomic_write_bytes
from backend.errors import CorruptFrameError

__all__ = [
    "read_image",
    "read_rgb",
    "read_depth_png",
    "read_label",
    "read_exr",
    "read_exr_channel",
    "write_exr",
    "read_npy",
    "read_mat",
    "read_json",
    "read_yaml",
    "read_pcd",
    "write_png",
    "write_json",
    "atomic_write_bytes",
    "require_same_size",
]


def _require_file(path: Path) -> Path:
    path = Path(path)
    if not path.is_file():
        raise CorruptFrameError(f"{path}: file is missing (expected by the dataset layout; see datasets/README.md)")
    if path.stat().st_size == 0:
        raise CorruptFrameError(f"{path}: file is empty (truncated download?)")
    return path


# -- images -------------------------------------------------------------------------------------------------
def read_image(path: str | Path) -> np.ndarray:
    """Decode a PNG / JPEG / TIFF unchanged (bit depth and channel count kept, BGR(A) order as stored by cv2).

    Returns:
        uint8 or uint16 array, [H, W] or [H, W, C].
    """
    path = _require_file(Path(path))
    data = np.fromfile(path, dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise CorruptFrameError(f"{path}: not a decodable image (corrupt or truncated file)")
    return img


def read_rgb(path: str | Path) -> np.ndarray:
    """Read a colour image as uint8[H, W, 3] in RGB order (grey is replicated, alpha dropped, 16-bit scaled)."""
    img = read_image(path)
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise CorruptFrameError(f"{path}: colour image has unsupported dtype {img.dtype}")
    if img.ndim == 2:
        return np.repeat(img[:, :, None], 3, axis=2)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    if img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    if img.shape[2] == 1:
        return np.repeat(img, 3, axis=2)
    raise CorruptFrameError(f"{path}: colour image has {img.shape[2]} channels, expected 1, 3 or 4")


def read_depth_png(path: str | Path, *, metres_per_unit: float) -> np.ndarray:
    """Read a single-channel integer depth PNG and convert it to float32 metres (0 stays 0 = missing).

    Args:
        metres_per_unit: scale of one stored unit, e.g. 1e-3 for millimetres, 1e-4 for YCB-Video's 10000.
    Returns:
        float32[H, W] metres.
    """
    img = read_image(path)
    if img.ndim == 3:
        if img.shape[2] == 1 or np.all(img == img[:, :, :1]):
            img = img[:, :, 0]
        else:
            raise CorruptFrameError(f"{path}: depth image has {img.shape[2]} distinct channels, expected one")
    if img.dtype not in (np.uint8, np.uint16, np.int32, np.float32):
        raise CorruptFrameError(f"{path}: depth image has unsupported dtype {img.dtype}")
    return (img.astype(np.float32) * np.float32(metres_per_unit)).astype(np.float32)


def read_label(path: str | Path) -> np.ndarray:
    """Read a label PNG (8 or 16 bit, read unchanged) as int32[H, W]; multi-channel labels use channel 0."""
    img = read_image(path)
    if img.ndim == 3:
        img = img[:, :, 0]  # cv2 gives BGR: for grey-in-RGB labels all channels are equal
    return img.astype(np.int32)


# -- EXR ----------------------------------------------------------------------------------------------------
def read_exr(path: str | Path) -> dict[str, np.ndarray]:
    """Read every channel of a scanline EXR as float32[H, W] arrays keyed by channel name ("R", "G", ...)."""
    import OpenEXR

    path = _require_file(Path(path))
    try:
        with OpenEXR.File(str(path), separate_channels=True) as f:
            chans = {name: np.asarray(ch.pixels, dtype=np.float32) for name, ch in f.channels().items()}
    except Exception as e:  # OpenEXR raises bare RuntimeError / Exception on bad input
        raise CorruptFrameError(f"{path}: not a readable EXR file ({e})") from e
    if not chans:
        raise CorruptFrameError(f"{path}: EXR file has no channels")
    return chans


def read_exr_channel(path: str | Path, *, channel: str = "R") -> np.ndarray:
    """Read one channel of an EXR as float32[H, W] (falls back to the first channel, e.g. 'Y' or 'Z')."""
    chans = read_exr(path)
    if channel in chans:
        return chans[channel]
    for alt in ("R", "Y", "Z", "G", "B"):
        if alt in chans:
            return chans[alt]
    return next(iter(chans.values()))


def write_exr(path: str | Path, channels: Mapping[str, np.ndarray], *, half: bool = True) -> Path:
    """Atomically write float channels (each [H, W]) to a ZIP-compressed EXR, as HALF or FLOAT pixels."""
    import OpenEXR

    path = Path(path)
    dtype = np.float16 if half else np.float32
    data = {k: np.ascontiguousarray(np.asarray(v, dtype=dtype)) for k, v in channels.items()}
    shapes = {v.shape for v in data.values()}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise ValueError(f"write_exr: channels must all be 2-D of one shape, got {sorted(shapes)}")
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_path(path) as tmp, OpenEXR.File(header, data) as f:
        f.write(str(tmp))
    return path


# -- arrays and metadata ------------------------------------------------------------------------------------
def read_npy(path: str | Path) -> np.ndarray:
    """Load a .npy array (no pickles)."""
    path = _require_file(Path(path))
    try:
        return np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise CorruptFrameError(f"{path}: not a readable .npy array ({e})") from e


def read_mat(path: str | Path) -> dict[str, Any]:
    """Load a MATLAB v5 .mat file with scipy (keys starting with '__' dropped)."""
    import scipy.io

    path = _require_file(Path(path))
    try:
        mat = scipy.io.loadmat(str(path))
    except Exception as e:  # scipy raises ValueError / MatReadError / TypeError on bad input
        raise CorruptFrameError(f"{path}: not a readable MATLAB .mat file ({e})") from e
    return {k: v for k, v in mat.items() if not k.startswith("__")}


def read_json(path: str | Path) -> Any:
    """Parse a JSON file."""
    path = _require_file(Path(path))
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CorruptFrameError(f"{path}: not valid JSON ({e})") from e


def read_yaml(path: str | Path) -> dict[str, Any]:
    """Parse a flat YAML mapping (e.g. ClearGrasp's camera_intrinsics.yaml); PyYAML when available."""
    path = _require_file(Path(path))
    text = path.read_text(encoding="utf-8", errors="replace")
    try:
        import yaml

        data = yaml.safe_load(text)
    except ImportError:
        data = {}
        for line in text.splitlines():
            line = line.split("#", 1)[0]
            if ":" in line and not line.startswith("%"):
                k, v = line.split(":", 1)
                v = v.strip().strip("'\"")
                try:
                    data[k.strip()] = float(v) if any(c in v for c in ".eE") else int(v)
                except ValueError:
                    data[k.strip()] = v
    except Exception as e:
        raise CorruptFrameError(f"{path}: not valid YAML ({e})") from e
    if not isinstance(data, dict):
        raise CorruptFrameError(f"{path}: expected a YAML mapping of keys to values")
    return data


# -- PCD (organized point clouds, OCID) ---------------------------------------------------------------------
_PCD_TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("U", 1): "u1", ("U", 2): "<u2", ("U", 4): "<u4",
              ("I", 1): "i1", ("I", 2): "<i2", ("I", 4): "<i4", ("U", 8): "<u8", ("I", 8): "<i8"}


def read_pcd(path: str | Path) -> tuple[np.ndarray, int, int]:
    """Read the XYZ of a PCD file (ASCII or binary; binary_compressed through Open3D), NaNs kept.

    Returns:
        (xyz float32[N, 3] in the file's units (metres for OCID), width, height); an organized cloud has
        N = width * height in row-major pixel order.
    """
    path = _require_file(Path(path))
    raw = path.read_bytes()
    header: dict[str, list[str]] = {}
    pos = 0
    while True:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise CorruptFrameError(f"{path}: PCD header has no DATA line (truncated file?)")
        line = raw[pos:end].decode("ascii", errors="replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        header[key.upper()] = vals
        if key.upper() == "DATA":
            break
    try:
        fields = header["FIELDS"]
        sizes = [int(s) for s in header["SIZE"]]
        types = header["TYPE"]
        counts = [int(c) for c in header.get("COUNT", ["1"] * len(fields))]
        width, height = int(header["WIDTH"][0]), int(header["HEIGHT"][0])
        n = int(header.get("POINTS", [width * height])[0])
        mode = header["DATA"][0].lower()
    except (KeyError, ValueError, IndexError) as e:
        raise CorruptFrameError(f"{path}: malformed PCD header ({e})") from e
    if not {"x", "y", "z"} <= set(fields):
        raise CorruptFrameError(f"{path}: PCD has no x/y/z fields (fields: {fields})")
    if mode == "ascii":
        try:
            vals = np.array(raw[pos:].split(), dtype=np.float64)
        except ValueError as e:
            raise CorruptFrameError(f"{path}: PCD ASCII data is not numeric ({e})") from e
        ncol = sum(counts)
        if vals.size != n * ncol:
            raise CorruptFrameError(f"{path}: PCD has {vals.size} values, expected {n}x{ncol} (truncated?)")
        table = vals.reshape(n, ncol)
        offs = np.cumsum([0] + counts)
        xyz = np.stack([table[:, offs[fields.index(c)]] for c in "xyz"], axis=1)
    elif mode == "binary":
        try:
            dtype = np.dtype([(f, _PCD_TYPES[(t, s)], (c,)) for f, s, t, c in zip(fields, sizes, types, counts)])
        except KeyError as e:
            raise CorruptFrameError(f"{path}: PCD field type {e} is not supported") from e
        need = n * dtype.itemsize
        if len(raw) - pos < need:
            raise CorruptFrameError(f"{path}: PCD binary data has {len(raw) - pos} bytes, expected {need} (truncated)")
        rec = np.frombuffer(raw, dtype=dtype, count=n, offset=pos)
        xyz = np.stack([rec[c][:, 0] for c in "xyz"], axis=1)
    else:
        import open3d as o3d

        pc = o3d.io.read_point_cloud(str(path), remove_nan_points=False, remove_infinite_points=False)
        xyz = np.asarray(pc.points)
        if len(xyz) != n:
            raise CorruptFrameError(f"{path}: Open3D read {len(xyz)} of {n} points from {mode} PCD")
    return xyz.astype(np.float32), width, height


# -- writing ------------------------------------------------------------------------------------------------
def write_png(path: str | Path, img: np.ndarray, *, rgb: bool = False, quality: int = 95) -> Path:
    """Atomically encode an image (PNG, or JPEG when the suffix says so); `rgb=True` means RGB input order."""
    path = Path(path)
    arr = np.asarray(img)
    if rgb and arr.ndim == 3:
        arr = cv2.cvtColor(arr, cv2.COLOR_RGB2BGR)
    ext = path.suffix.lower() or ".png"
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] if ext in (".jpg", ".jpeg") else []
    ok, buf = cv2.imencode(ext, arr, params)
    if not ok:
        raise ValueError(f"could not encode an image of shape {arr.shape} dtype {arr.dtype} as {ext}")
    return atomic_write_bytes(path, buf.tobytes())


def write_json(path: str | Path, obj: Any, *, indent: int | None = 2) -> Path:
    """Atomically write an object as JSON (UTF-8)."""
    return atomic_write_bytes(path, json.dumps(obj, indent=indent).encode("utf-8"))


def require_same_size(ref_path: Path, ref: np.ndarray, other_path: Path, other: np.ndarray) -> None:
    """Raise `CorruptFrameError` naming both files when two images of one frame differ in height/width."""
    if ref.shape[:2] != other.shape[:2]:
        raise CorruptFrameError(
            f"{other_path} is {other.shape[1]}x{other.shape[0]} but {ref_path} is {ref.shape[1]}x{ref.shape[0]}: "
            "the images of one frame must have the same size (resize them together or re-extract the dataset)"
        )

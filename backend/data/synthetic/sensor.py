"""Camera models of real RGB-D sensors and the switchable sensor-realism model (pure numpy maths).

Camera convention (OpenCV): x right, y down, z forward along the optical axis; `Camera.pose` is the 4x4
camera-to-world transform in metres. Depth is planar z in metres, 0 = missing.

Noise model: axial noise sigma(z) = sigma_base + sigma_quad * z**2 (metres; the structured-light / stereo
law of Khoshelham & Elberink 2012 and Nguyen et al. 2012), optional disparity quantisation
(z step = z**2 * q / (f * B)), dropout at depth edges and grazing angles, holes where the projector / second
imager cannot see the point (stereo shadow, computed by the renderer with rays) and range limits.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import cv2
import numpy as np

from backend.config_json import JsonConfig, require, require_int, require_number
from backend.data.frame import CameraIntrinsics

__all__ = [
    "CameraModel", "CAMERA_MODELS", "camera_model", "Camera", "look_at", "SensorConfig",
    "axial_sigma", "add_axial_noise", "quantize_disparity", "edge_dropout_mask", "grazing_dropout_mask",
    "speckle_mask",
]


@dataclass(frozen=True)
class CameraModel:
    """One real sensor: reference intrinsics, depth range, stereo baseline and noise coefficients."""

    name: str
    description: str
    ref_width: int  # resolution the reference intrinsics belong to (pixels)
    ref_height: int
    fx: float  # reference focal lengths and principal point (pixels)
    fy: float
    cx: float
    cy: float
    min_depth: float  # closer than this reads 0 (metres)
    max_depth: float  # farther than this reads 0 (metres)
    baseline: float  # emitter / second imager offset along +x for the shadow model (metres)
    sigma_base: float  # axial noise at z = 0 (metres)
    sigma_quad: float  # axial noise growth (1 / metre): sigma = sigma_base + sigma_quad * z**2
    subpixel: float  # disparity quantisation step in pixels (0 = time-of-flight, none)

    def intrinsics(self, width: int = 640, height: int = 480) -> CameraIntrinsics:
        """Intrinsics at another resolution: focal length scales with the width, the extra or missing
        rows are centred (a 16:9 sensor read out at 4:3 sees more vertically, as the real 4:3 modes do)."""
        s = width / self.ref_width
        cx = (self.cx + 0.5) * s - 0.5
        cy = (self.cy + 0.5) * s - 0.5 + 0.5 * (height - self.ref_height * s)
        return CameraIntrinsics(self.fx * s, self.fy * s, cx, cy, int(width), int(height))


CAMERA_MODELS: dict[str, CameraModel] = {
    m.name: m
    for m in (
        CameraModel("realsense_d435", "Intel RealSense D435 (active stereo, colour-aligned 640x480)",
                    640, 480, 615.96, 616.18, 321.2, 243.6, 0.2, 4.0, 0.050, 0.0008, 0.0030, 0.08),
        CameraModel("realsense_d415", "Intel RealSense D415 (active stereo, narrower, less noisy)",
                    640, 480, 612.0, 612.2, 318.4, 242.3, 0.3, 4.0, 0.055, 0.0005, 0.0016, 0.08),
        CameraModel("kinect_azure", "Azure Kinect (time of flight), GraspNet-1Billion 'kinect' intrinsics",
                    1280, 720, 631.55, 631.21, 638.44, 366.50, 0.25, 4.0, 0.032, 0.0008, 0.0012, 0.0),
        CameraModel("primesense", "PrimeSense / Kinect v1 / Xtion (structured light), LINEMOD intrinsics",
                    640, 480, 572.4114, 573.57043, 325.2611, 242.04899, 0.4, 4.5, 0.075, 0.0012, 0.0019, 0.125),
        CameraModel("phoxi", "Photoneo PhoXi M-like (structured light, top-down bins), WISDOM intrinsics",
                    1032, 772, 1105.0, 1105.0, 511.5, 384.0, 0.4, 2.0, 0.12, 0.0002, 0.0005, 0.0),
    )
}


def camera_model(name: str) -> CameraModel:
    """Look a sensor up by name (`realsense_d435`, `realsense_d415`, `kinect_azure`, `primesense`, `phoxi`)."""
    if name not in CAMERA_MODELS:
        raise ValueError(f"unknown camera model {name!r}; known: {', '.join(CAMERA_MODELS)}")
    return CAMERA_MODELS[name]


@dataclass(frozen=True)
class Camera:
    """A posed camera: intrinsics, 4x4 camera-to-world pose (OpenCV axes) and the sensor model it stands for."""

    intrinsics: CameraIntrinsics
    pose: np.ndarray
    model: CameraModel

    def __post_init__(self) -> None:
        pose = np.asarray(self.pose, np.float64)
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            raise ValueError(f"Camera.pose must be a finite 4x4 matrix, got shape {pose.shape}")
        object.__setattr__(self, "pose", pose)


def look_at(eye: np.ndarray, target: np.ndarray, *, up: np.ndarray = np.array([0.0, 0.0, 1.0]), roll: float = 0.0) -> np.ndarray:
    """4x4 camera-to-world pose (OpenCV: x right, y down, z forward) at `eye` looking at `target` (metres).

    `roll` rotates about the optical axis (radians). A view straight down uses world +y as the up hint.
    """
    eye, target = np.asarray(eye, np.float64), np.asarray(target, np.float64)
    z = target - eye
    z /= np.linalg.norm(z)
    if abs(float(np.dot(z, up))) > 0.999:
        up = np.array([0.0, 1.0, 0.0])
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll), np.sin(roll)
    x, y = c * x + s * y, -s * x + c * y
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = x, y, z, eye
    return pose


@dataclass(frozen=True)
class SensorConfig(JsonConfig):
    """Which sensor effects to simulate; the coefficients come from the `CameraModel` unless overridden."""

    _tuples = ("transparent_modes",)

    axial_noise: bool = True  # Gaussian depth noise with sigma(z) = base + quad * z**2
    sigma_base: float | None = None  # override the camera's sigma_base (metres)
    sigma_quad: float | None = None  # override the camera's sigma_quad (1 / metre)
    disparity_quantization: bool = True  # stereo sensors resolve disparity in steps of `subpixel` pixels
    edge_dropout: bool = True  # holes along depth discontinuities (mixed pixels the sensor rejects)
    edge_threshold: float = 0.03  # depth jump that makes an edge (metres)
    edge_width: int = 2  # half-width of the band around an edge where pixels may drop (pixels)
    edge_dropout_prob: float = 0.5  # probability that a pixel in the edge band drops
    grazing_dropout: bool = True  # holes where the surface is seen at a grazing angle
    grazing_angle_deg: float = 75.0  # incidence angle where dropout starts (degrees, 90 = tangent)
    stereo_shadow: bool = True  # holes where the emitter / second imager can't see the point
    range_limits: bool = True  # depth outside [min_depth, max_depth] reads 0
    speckle_prob: float = 0.0006  # seeds of small random holes per pixel (specular glints, IR interference)
    transparent_depth: bool = True  # transparent objects read missing / the surface behind them
    transparent_modes: tuple[float, float, float] = (0.35, 0.35, 0.30)  # weights of missing, background, mixed
    refraction: bool = True  # RGB of transparent objects: refracted, tinted background + Fresnel reflection
    shadows: bool = True  # cast shadow rays for the lights
    rgb_noise: float = 2.0  # std of additive RGB noise (8-bit units)

    def __post_init__(self) -> None:
        c = "SensorConfig"
        for f in fields(self):
            if f.type in ("bool", bool):
                require(isinstance(getattr(self, f.name), bool), c, f.name, f"must be true or false, got "
                        f"{getattr(self, f.name)!r}")
        for name in ("sigma_base", "sigma_quad"):
            require_number(getattr(self, name), c, name, lo=0.0, hi=1e3, none_ok=True)
        require(isinstance(self.edge_threshold, (int, float)) and self.edge_threshold > 0, c, "edge_threshold",
                f"must be > 0 metres, got {self.edge_threshold!r}")
        require_int(self.edge_width, c, "edge_width", lo=0, hi=1024)
        for name in ("edge_dropout_prob", "speckle_prob"):
            require_number(getattr(self, name), c, name, lo=0.0, hi=1.0)
        require(isinstance(self.grazing_angle_deg, (int, float)) and 0.0 < self.grazing_angle_deg < 90.0, c,
                "grazing_angle_deg", f"must be in (0, 90) degrees, got {self.grazing_angle_deg!r}")
        w = self.transparent_modes
        require(isinstance(w, (list, tuple)) and len(w) == 3 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and x >= 0 for x in w) and sum(w) > 0, c,
            "transparent_modes", f"must be 3 non-negative weights (missing, background, mixed), got {w!r}")
        object.__setattr__(self, "transparent_modes", tuple(float(x) for x in w))
        require_number(self.rgb_noise, c, "rgb_noise", lo=0.0, hi=255.0)

    @classmethod
    def ideal(cls) -> "SensorConfig":
        """A perfect sensor: every effect off (ground-truth renders, tests)."""
        off = {f.name: False for f in fields(cls) if f.type in ("bool", bool)}
        return cls(**off, speckle_prob=0.0, rgb_noise=0.0)

    def sigmas(self, model: CameraModel) -> tuple[float, float]:
        """(sigma_base, sigma_quad) in effect for `model`."""
        return (model.sigma_base if self.sigma_base is None else self.sigma_base,
                model.sigma_quad if self.sigma_quad is None else self.sigma_quad)


# -- pure depth corruption functions ----------------------------------------------------------------------


def axial_sigma(z: np.ndarray, sigma_base: float, sigma_quad: float) -> np.ndarray:
    """Axial noise std (metres) at planar depth z (metres): sigma_base + sigma_quad * z**2."""
    return sigma_base + sigma_quad * np.square(z)


def add_axial_noise(depth: np.ndarray, rng: np.random.Generator, sigma_base: float, sigma_quad: float) -> np.ndarray:
    """Depth float32[H, W] metres plus Gaussian noise of std `axial_sigma(z)`; missing pixels (0) stay 0."""
    depth = np.asarray(depth, np.float32)
    noise = rng.standard_normal(depth.shape, dtype=np.float32)
    noise *= axial_sigma(depth, np.float32(sigma_base), np.float32(sigma_quad))
    noise += depth
    noise[depth <= 0] = 0.0
    return noise


def quantize_disparity(depth: np.ndarray, focal: float, baseline: float, step_px: float) -> np.ndarray:
    """Round depth (metres) to the nearest disparity level f*B/z in multiples of `step_px` pixels."""
    if step_px <= 0 or baseline <= 0:
        return depth
    depth = np.asarray(depth, np.float32)
    fb = np.float32(focal * baseline)
    valid = depth > 0
    levels = np.zeros(depth.shape, np.float32)  # disparity in steps of step_px
    np.divide(fb / np.float32(step_px), depth, out=levels, where=valid)
    q = np.round(levels)
    q *= np.float32(step_px)
    out = np.zeros(depth.shape, np.float32)
    np.divide(fb, q, out=out, where=valid & (q > 0))
    return out


_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))  # scipy.ndimage's default (4-connected) structure


def _dilate(mask: np.ndarray, iterations: int) -> np.ndarray:
    """`scipy.ndimage.binary_dilation(mask, iterations=iterations)` (4-connected, outside = False) with cv2."""
    if iterations <= 0:
        return mask
    return cv2.dilate(mask.view(np.uint8), _CROSS, iterations=iterations).view(bool)


def _bernoulli(mask: np.ndarray, rng: np.random.Generator, prob: float) -> np.ndarray:
    """The pixels of bool `mask` kept each with probability `prob` (randoms drawn only for the mask's pixels)."""
    idx = np.flatnonzero(mask)
    out = np.zeros(mask.shape, bool)
    out.ravel()[idx[rng.random(len(idx), dtype=np.float32) < prob]] = True
    return out


def edge_dropout_mask(depth: np.ndarray, rng: np.random.Generator, *, threshold: float, width: int, prob: float) -> np.ndarray:
    """bool[H, W]: pixels near depth discontinuities (jump > `threshold` metres, or next to missing depth)
    within `width` pixels that drop out, each with probability `prob`."""
    d = depth
    jump = np.zeros(d.shape, bool)
    dx = np.abs(np.diff(d, axis=1)) > threshold
    dy = np.abs(np.diff(d, axis=0)) > threshold
    jump[:, 1:] |= dx
    jump[:, :-1] |= dx
    jump[1:, :] |= dy
    jump[:-1, :] |= dy
    if width > 1:
        jump = _dilate(jump, width - 1)
    return _bernoulli(jump, rng, prob)


def grazing_dropout_mask(cos_incidence: np.ndarray, rng: np.random.Generator, *, angle_deg: float) -> np.ndarray:
    """bool[H, W]: dropout where the angle between view ray and normal exceeds `angle_deg`, with probability
    rising linearly from 0 at `angle_deg` to 1 at 90 degrees. `cos_incidence` is |cos| of that angle."""
    c = np.asarray(cos_incidence)
    idx = np.flatnonzero(c < np.cos(np.radians(angle_deg)))  # only these can drop
    ang = np.degrees(np.arccos(np.clip(c.ravel()[idx], 0.0, 1.0)))
    p = np.clip((ang - angle_deg) / (90.0 - angle_deg), 0.0, 1.0)
    out = np.zeros(c.shape, bool)
    out.ravel()[idx[rng.random(len(idx)) < p]] = True
    return out


def speckle_mask(shape: tuple[int, int], rng: np.random.Generator, *, prob: float) -> np.ndarray:
    """bool[H, W]: small random holes (seeds with probability `prob`, grown by 1-2 pixels)."""
    if prob <= 0:
        return np.zeros(shape, bool)
    n = int(np.prod(shape))
    seeds = np.zeros(shape, bool)  # Bernoulli(prob) per pixel: a binomial count at uniform distinct pixels
    seeds.ravel()[rng.choice(n, size=int(rng.binomial(n, prob)), replace=False)] = True
    grown = _dilate(seeds, 1)
    return _bernoulli(grown, rng, 0.7) | seeds

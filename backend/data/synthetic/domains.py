"""The synthetic target domains, one per benchmark of the paper, as validated, JSON round-tripping configs.

| domain        | like         | sensor          | layout | scene                                              |
|---------------|--------------|-----------------|--------|----------------------------------------------------|
| `tabletop`    | OCID         | primesense      | ocid   | household clutter on a table or the floor, objects added one per frame |
| `transparent` | ClearGrasp   | realsense_d415  | repsam | glass and clear plastic among a few opaque items   |
| `clutter`     | GraspNet-1B  | realsense_d435  | repsam | dense piles, objects lying on each other           |
| `bin`         | WISDOM       | phoxi           | repsam | bin picking, top-down                              |
| `sequence`    | YCB-Video    | kinect_azure    | repsam | a camera orbiting one scene, consecutive frames    |
| `textureless` | LINEMOD/BOP  | primesense      | bop    | uniform grey / white industrial parts, fixed model library |

`natural` (the source domain) is rendered by `backend.data.synthetic.natural` and written in the repsam layout.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

from backend.config_json import (JsonConfig, require, require_int, require_number, require_str,
                                 require_strings)
from backend.data.synthetic.objects import FAMILIES, HOUSEHOLD, INDUSTRIAL
from backend.data.synthetic.sensor import CAMERA_MODELS, SensorConfig

__all__ = ["DomainConfig", "DOMAINS", "ROBOTIC_DOMAINS", "ALL_DOMAINS", "domain_config"]

_LAYOUTS = ("repsam", "ocid", "bop")
_SUPPORTS = ("table", "floor_or_table", "bin", "plain_table")
_TRAJECTORIES = ("fixed", "orbit", "views")


def _range(name: str, v: Any, lo: float, hi: float | None = None) -> tuple[float, float]:
    ok = isinstance(v, (list, tuple)) and len(v) == 2 and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
    t = tuple(float(x) for x in v) if ok else (0.0, 0.0)
    require(ok and lo <= t[0] <= t[1] and (hi is None or t[1] <= hi), "DomainConfig", name,
            f"must be (low, high) with {lo} <= low <= high{'' if hi is None else f' <= {hi}'}, got {v!r}")
    return t  # type: ignore[return-value]


@dataclass(frozen=True)
class DomainConfig(JsonConfig):
    """How one synthetic domain builds scenes, poses cameras and writes files."""

    _nested = {"sensor": SensorConfig}
    _tuples = ("families", "n_objects", "distance", "elevation_deg", "object_scale")

    name: str  # domain name, written to metadata.json
    layout: str = "repsam"  # on-disk layout: repsam | ocid | bop
    camera: str = "realsense_d435"  # sensor model (sensor.CAMERA_MODELS)
    support: str = "table"  # table | floor_or_table | bin | plain_table
    n_objects: tuple[int, int] = (4, 10)  # objects per scene (inclusive range, before placement failures)
    families: tuple[str, ...] = HOUSEHOLD  # object families drawn uniformly
    object_scale: tuple[float, float] = (1.0, 1.0)  # uniform size multiplier per object (smaller items in piles)
    transparent_fraction: float = 0.0  # chance that an object of a transparent-capable family is glass
    min_transparent: int = 0  # at least this many transparent objects per scene (when possible)
    textureless: bool = False  # uniform grey / white materials, no texture
    lie_down_prob: float = 0.2  # chance that a can / bottle / cylinder rests on its side
    tumble_prob: float = 0.0  # chance of a random face-down rest (piles)
    spread: float = 0.22  # half-size of the placement area (metres)
    distance: tuple[float, float] = (0.6, 1.0)  # camera distance to the workspace centre (metres)
    elevation_deg: tuple[float, float] = (35.0, 70.0)  # camera elevation above the support plane
    roll_deg: float = 5.0  # max camera roll about the optical axis
    frames_per_scene: int = 1  # frames rendered from one scene (a sequence, views, or incremental clutter)
    trajectory: str = "views"  # fixed (one camera) | orbit (smooth path) | views (independent cameras)
    incremental: bool = False  # frame j shows the first ceil(N (j+1) / frames_per_scene) objects (OCID)
    model_library: int = 0  # > 0: objects come from a fixed library of this many models (BOP obj ids)
    sensor: SensorConfig = field(default_factory=SensorConfig)  # sensor realism switches

    def __post_init__(self) -> None:
        c = "DomainConfig"
        require_str(self.name, c, "name", empty_ok=False, max_len=64)
        require(self.layout in _LAYOUTS, c, "layout", f"must be one of {_LAYOUTS}, got {self.layout!r}")
        require(self.camera in CAMERA_MODELS, c, "camera",
                f"must be one of {sorted(CAMERA_MODELS)}, got {self.camera!r}")
        require(self.support in _SUPPORTS, c, "support", f"must be one of {_SUPPORTS}, got {self.support!r}")
        n = self.n_objects
        require(isinstance(n, (list, tuple)) and len(n) == 2 and all(
            isinstance(x, int) and not isinstance(x, bool) for x in n) and 1 <= n[0] <= n[1] <= 64, c, "n_objects",
            f"must be (low, high) with 1 <= low <= high <= 64, got {n!r}")
        object.__setattr__(self, "n_objects", tuple(n))
        fams = require_strings(self.families, c, "families", min_items=1, max_items=len(FAMILIES) * 4)
        bad = [f for f in fams if f not in FAMILIES]
        require(not bad, c, "families", f"must be a non-empty subset of {FAMILIES}, got unknown {bad}")
        object.__setattr__(self, "families", fams)
        for name in ("transparent_fraction", "lie_down_prob", "tumble_prob"):
            require_number(getattr(self, name), c, name, lo=0.0, hi=1.0)
        require_int(self.min_transparent, c, "min_transparent", lo=0, hi=64)
        for name in ("textureless", "incremental"):
            v = getattr(self, name)
            require(isinstance(v, bool), c, name, f"must be true or false, got {v!r}")
        require_number(self.spread, c, "spread", lo=0.02, hi=2.0)
        object.__setattr__(self, "object_scale", _range("object_scale", self.object_scale, 0.1, 5.0))
        object.__setattr__(self, "distance", _range("distance", self.distance, 0.1, 5.0))
        object.__setattr__(self, "elevation_deg", _range("elevation_deg", self.elevation_deg, 5.0, 90.0))
        require_number(self.roll_deg, c, "roll_deg", lo=0.0, hi=180.0)
        require_int(self.frames_per_scene, c, "frames_per_scene", lo=1, hi=10**5)
        require(self.trajectory in _TRAJECTORIES, c, "trajectory",
                f"must be one of {_TRAJECTORIES}, got {self.trajectory!r}")
        require_int(self.model_library, c, "model_library", lo=0, hi=10**5)
        require(self.layout != "bop" or self.model_library > 0, c, "model_library",
                "must be > 0 for the bop layout (BOP needs obj ids and models/)")
        if isinstance(self.sensor, dict):
            object.__setattr__(self, "sensor", SensorConfig.from_dict(self.sensor))
        require(isinstance(self.sensor, SensorConfig), c, "sensor",
                f"must be a SensorConfig or a dict, got {type(self.sensor).__name__}")


DOMAINS: dict[str, DomainConfig] = {
    c.name: c
    for c in (
        DomainConfig("tabletop", layout="ocid", camera="primesense", support="floor_or_table", n_objects=(4, 10),
                     lie_down_prob=0.25, spread=0.25, distance=(0.75, 1.15), elevation_deg=(35.0, 70.0),
                     frames_per_scene=4, trajectory="fixed", incremental=True,
                     families=("box", "cylinder", "can", "bottle", "mug", "bowl", "sphere", "torus", "convex")),
        DomainConfig("transparent", camera="realsense_d415", support="table", n_objects=(3, 6),
                     families=("glass", "bottle", "bowl", "glass", "bottle", "sphere", "convex", "box", "can", "mug"),
                     transparent_fraction=0.85, min_transparent=2, lie_down_prob=0.1, spread=0.16,
                     distance=(0.45, 0.7), elevation_deg=(35.0, 65.0)),
        DomainConfig("clutter", camera="realsense_d435", support="table", n_objects=(14, 24), lie_down_prob=0.45,
                     tumble_prob=0.25, spread=0.15, distance=(0.6, 0.8), elevation_deg=(55.0, 85.0),
                     object_scale=(0.6, 0.9)),
        DomainConfig("bin", camera="phoxi", support="bin", n_objects=(8, 16), families=HOUSEHOLD + INDUSTRIAL,
                     lie_down_prob=0.5, tumble_prob=0.4, spread=0.2, distance=(0.85, 1.0),
                     elevation_deg=(86.0, 90.0), roll_deg=180.0, object_scale=(0.7, 1.0)),
        DomainConfig("sequence", camera="kinect_azure", support="table", n_objects=(5, 9), lie_down_prob=0.2,
                     spread=0.18, distance=(0.45, 0.65), elevation_deg=(30.0, 60.0), frames_per_scene=16,
                     trajectory="orbit"),
        DomainConfig("textureless", layout="bop", camera="primesense", support="plain_table", n_objects=(4, 8),
                     families=INDUSTRIAL, textureless=True, lie_down_prob=0.3, spread=0.15,
                     distance=(0.5, 0.75), elevation_deg=(40.0, 75.0), frames_per_scene=2, model_library=12),
    )
}
ROBOTIC_DOMAINS: tuple[str, ...] = tuple(DOMAINS)
ALL_DOMAINS: tuple[str, ...] = ROBOTIC_DOMAINS + ("natural",)


def domain_config(name: str, **overrides: Any) -> DomainConfig:
    """The preset of a robotic domain, optionally with fields replaced (validated again)."""
    if name not in DOMAINS:
        raise ValueError(f"unknown synthetic domain {name!r}; known: {', '.join(ALL_DOMAINS)}")
    return replace(DOMAINS[name], **overrides) if overrides else DOMAINS[name]

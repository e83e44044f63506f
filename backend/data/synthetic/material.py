"""The surface appearance of a synthetic object (`Material`) and the names of the procedural textures it can use.

Below both `textures` (which draws the patterns a material names) and `shading` (which lights it).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from typing import Any

__all__ = ["TEXTURES", "Material"]

TEXTURES: tuple[str, ...] = ("none", "noise", "stripes", "checker", "blocks", "wood", "tiles")
_DEPTH_MODES = (None, "missing", "background", "mixed")


def _rgb(name: str, v: Any) -> tuple[float, float, float]:
    t = tuple(float(x) for x in v)
    if len(t) != 3 or not all(0.0 <= x <= 1.0 for x in t):
        raise ValueError(f"Material.{name} must be three linear RGB values in [0, 1], got {v!r}")
    return t  # type: ignore[return-value]


@dataclass(frozen=True)
class Material:
    """Surface appearance of one object or support.

    Attributes are linear RGB in [0, 1] and metres; see the field comments.
    """

    name: str = "plastic"  # human-readable kind, written to the frame's metadata
    albedo: tuple[float, float, float] = (0.6, 0.6, 0.6)  # base diffuse colour
    texture: str = "none"  # one of TEXTURES: procedural pattern mixing albedo and color2
    color2: tuple[float, float, float] = (0.1, 0.1, 0.1)  # second colour of the pattern
    texture_scale: float = 0.02  # pattern period in metres
    texture_seed: int = 0  # decorrelates the noise of different objects
    band: tuple[float, float] | None = None  # local z range (m) the pattern covers (can labels); None = all
    specular: float = 0.2  # Blinn-Phong specular weight
    shininess: float = 30.0  # Blinn-Phong exponent
    transparent: bool = False  # glass / clear plastic: refracted background, corrupted sensor depth
    ior: float = 1.5  # index of refraction (Fresnel and the refraction offset)
    tint: tuple[float, float, float] = (0.92, 0.96, 0.98)  # transmission colour of a transparent material
    refraction_strength: float = 0.7  # 0 = straight through, 1 = full entry refraction (solid glass)
    depth_mode: str | None = None  # transparent depth: missing | background | mixed; None = sensor draws one

    def __post_init__(self) -> None:
        object.__setattr__(self, "albedo", _rgb("albedo", self.albedo))
        object.__setattr__(self, "color2", _rgb("color2", self.color2))
        object.__setattr__(self, "tint", _rgb("tint", self.tint))
        if self.texture not in TEXTURES:
            raise ValueError(f"Material.texture must be one of {TEXTURES}, got {self.texture!r}")
        if not self.texture_scale > 0:
            raise ValueError(f"Material.texture_scale must be > 0 metres, got {self.texture_scale!r}")
        if self.band is not None:
            band = tuple(float(x) for x in self.band)
            if len(band) != 2 or band[0] >= band[1]:
                raise ValueError(f"Material.band must be (z_low, z_high) with z_low < z_high, got {self.band!r}")
            object.__setattr__(self, "band", band)
        if not 0.0 <= self.specular <= 2.0:
            raise ValueError(f"Material.specular must be in [0, 2], got {self.specular!r}")
        if not self.shininess >= 1.0:
            raise ValueError(f"Material.shininess must be >= 1, got {self.shininess!r}")
        if not 1.0 <= self.ior <= 3.0:
            raise ValueError(f"Material.ior must be in [1, 3], got {self.ior!r}")
        if not 0.0 <= self.refraction_strength <= 1.0:
            raise ValueError(f"Material.refraction_strength must be in [0, 1], got {self.refraction_strength!r}")
        if self.depth_mode not in _DEPTH_MODES:
            raise ValueError(f"Material.depth_mode must be one of {_DEPTH_MODES}, got {self.depth_mode!r}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Material":
        d = dict(d)
        if d.get("band") is not None:
            d["band"] = tuple(d["band"])
        return cls(**d)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_json(cls, s: str) -> "Material":
        return cls.from_dict(json.loads(s))

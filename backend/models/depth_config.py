"""Gated depth fusion's config, `DepthConfig` (torch-free; the module it configures is `depth_fusion`)."""

from __future__ import annotations

from dataclasses import dataclass, field

from backend.config_json import JsonConfig, require

__all__ = ["DepthConfig"]


@dataclass
class DepthConfig(JsonConfig):
    """Gated depth fusion on the image embedding (see backend.models.depth_fusion).

    Args:
        width: base channels of the ResNet-18-shaped depth encoder (64 = ResNet-18; 16 suits sam-tiny).
        gate_hidden: hidden channels of the gate MLP.
        gate_bias: initial gate bias (sigmoid(-4) ~ 0.018: fusion starts close to identity on F_rgb).
        checkpoint: local safetensors of a pretrained depth encoder to load (None = train from scratch).
        min_std_m: floor of the per-image depth standard deviation used to normalise depth, metres.
    """

    enabled: bool = field(default=False, metadata={"help": "fuse depth into the embedding before the mask decoder"})
    width: int = 16
    gate_hidden: int = 32
    gate_bias: float = -4.0
    checkpoint: str | None = None
    min_std_m: float = 0.05

    def __post_init__(self) -> None:
        c = "DepthConfig"
        for f in ("width", "gate_hidden"):
            v = getattr(self, f)
            require(isinstance(v, int) and v >= 1, c, f, f"must be an integer >= 1, got {v!r}")
        require(self.min_std_m > 0, c, "min_std_m", f"must be > 0 metres, got {self.min_std_m}")

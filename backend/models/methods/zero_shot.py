"""`zero-shot`: SAM as it is. Nothing trains (a run of 0 steps); its adapter/ folder is not written."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from backend.models.methods import Method, Shapes, register

if TYPE_CHECKING:
    from torch import nn

    from backend.models.adapter_config import AdapterConfig


class ZeroShot(Method):
    name = "zero-shot"
    label = "zero-shot"
    order = 0
    trains = False
    adapts_encoder = False
    in_studio = False

    def attach(self, model: nn.Module, cfg: AdapterConfig, *, total_steps: int) -> nn.Module:
        return model

    def encoder_params(self, cfg: AdapterConfig, shapes: Shapes) -> int:
        return 0

    def save(self, model: nn.Module, cfg: AdapterConfig, directory: Path) -> None:
        return None

    def load(self, base: nn.Module, cfg: AdapterConfig, directory: Path) -> nn.Module:
        return base


register(ZeroShot())

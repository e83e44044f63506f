"""`decoder-only`: the encoder frozen, the mask decoder trained as in every method (the study's positive control:
an encoder adapter must beat it to show that adapting the encoder helps)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from backend.models.methods import Method, Shapes, register
from backend.models.methods.common import load_tensors, save_tensors, train_decoder

if TYPE_CHECKING:
    from torch import nn

    from backend.models.adapter_config import AdapterConfig

DECODER_FILE = "mask_decoder.safetensors"


class DecoderOnly(Method):
    name = "decoder-only"
    label = "decoder-only"
    order = 10
    adapts_encoder = False
    in_studio = False

    def attach(self, model: nn.Module, cfg: AdapterConfig, *, total_steps: int) -> nn.Module:
        train_decoder(model)  # the same decoder training as every method (train_decoder is not optional here)
        return model

    def encoder_params(self, cfg: AdapterConfig, shapes: Shapes) -> int:
        return 0

    def save(self, model: nn.Module, cfg: AdapterConfig, directory: Path) -> Path:
        directory.mkdir(parents=True, exist_ok=True)
        save_tensors(model.mask_decoder.state_dict(), directory / DECODER_FILE)
        return directory

    def load(self, base: nn.Module, cfg: AdapterConfig, directory: Path) -> nn.Module:
        base.mask_decoder.load_state_dict(load_tensors(directory / DECODER_FILE))
        return base


register(DecoderOnly())

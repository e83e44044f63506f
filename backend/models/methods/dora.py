"""`dora`: DoRA (Liu et al. 2024), LoRA's direction update plus a trained magnitude per output feature (PEFT's
`use_dora`), one rank for every block."""

from __future__ import annotations

from backend.models.methods import register
from backend.models.methods.lora import Lora


class Dora(Lora):
    name = "dora"
    label = "DoRA"
    order = 50
    use_dora = True


register(Dora())

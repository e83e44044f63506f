"""PEFT's merge gives the adapted encoder's output with plain weights: LoRA with RepSAM's per-block ranks, DoRA,
AdaLoRA and VeRA, on a small random sam-tiny (64 px input); the loaded model keeps its adapters."""

from __future__ import annotations

import pytest
import torch

from backend.models.merged import leftover_adapter_modules, merged_sam
from backend.models.adapter_config import AdapterConfig
from backend.models.adapters import module_shapes, peft_config
from backend.models.loading import at_input_size_handle
from tests.helpers import random_sam_tiny

CONFIGS = {
    "repsam": AdapterConfig(method="repsam", ranks={b: (4 if b < 6 else 8) for b in range(12)}),
    "dora": AdapterConfig(method="dora", rank=4),
    "adalora": AdapterConfig(method="adalora"),
    "vera": AdapterConfig(method="vera", vera_rank=16),
}


def small_with(name: str):
    """A random sam-tiny at 64 px holding adapter `name` and a LoRA (PEFT keeps one adapter type per model, so
    the LoRA is there only beside the LoRA-typed methods)."""
    torch.manual_seed(0)
    h = at_input_size_handle(random_sam_tiny(0), 64)
    h.add_adapter(name, peft_config(CONFIGS[name], blocks=12, total_steps=100, shapes=module_shapes(h.base)))
    if name in ("repsam", "dora"):
        h.add_adapter("other", peft_config(AdapterConfig(method="lora", rank=2), blocks=12, total_steps=100))
    with torch.no_grad():  # trained-looking adapters: every adapter weight non-zero
        for n, p in h.peft.named_parameters():
            if any(k in n for k in ("lora_", "vera_lambda", "magnitude")) and "mask_decoder" not in n:
                p.add_(torch.randn_like(p) * 0.05)
    return h


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_merged_encoder_equals_the_adapted_one(name):
    small = small_with(name)
    names = sorted(small.adapters)
    x = torch.randn(1, 3, 64, 64, generator=torch.Generator().manual_seed(1))
    with small.using(name) as sam, torch.no_grad():
        adapted = sam.get_image_embeddings(x)
    with small.using(None) as sam, torch.no_grad():
        base = sam.get_image_embeddings(x)
    merged = merged_sam(small, name)
    assert not leftover_adapter_modules(merged)
    with torch.no_grad():
        got = merged.get_image_embeddings(x)
    assert (adapted - base).abs().max() > 1e-3  # the adapter changes the encoder, so equality below means something
    torch.testing.assert_close(got, adapted, atol=1e-4, rtol=1e-4)
    assert sorted(small.adapters) == names  # the loaded model still holds every adapter, unmerged
    with small.using(name) as sam, torch.no_grad():
        torch.testing.assert_close(sam.get_image_embeddings(x), adapted)


@pytest.mark.slow  # two sam-tiny embeddings per frame and a merge
def test_a_predictor_on_the_merged_encoder_gives_the_unmerged_masks_and_shares_its_cache():
    """The shipped LoRA (its real weights; sam-tiny run at 128 px to keep the test cheap), merged vs PEFT's forward."""
    from pathlib import Path

    import numpy as np

    from backend.errors import ModelError
    from backend.models.cache import EmbeddingCache
    from backend.models.loading import load_model
    from backend.models.merged import MergedEncoder
    from backend.models.predictor import SamPredictor
    from backend.models.prompt import Prompt
    from tests.backend.models.sam_builders import make_frame

    lora = Path(__file__).resolve().parents[3] / "backend" / "models" / "weights" / "adapters" / "lora" / "adapter"
    h = at_input_size_handle(load_model("sam-tiny"), 128)
    plain_bytes = sum(p.numel() * p.element_size() for p in h.base.vision_encoder.parameters())
    h.load_adapter(lora, name="lora")
    enc = MergedEncoder(h, "lora")
    assert enc.nbytes == plain_bytes  # the merged copy: exactly the plain encoder's weights, no adapter left
    merged, plain = SamPredictor(h, adapter="lora", encoder=enc), SamPredictor(h, adapter="lora")
    for seed in (0, 1):
        f = make_frame(seed=seed)
        merged.set_image(f)
        plain.set_image(f)
        torch.testing.assert_close(merged.image_embedding, plain.image_embedding, atol=1e-4, rtol=1e-4)
        for p in (Prompt.point(45, 35), Prompt.from_box([30, 22, 66, 50])):
            a, b = merged.predict(p), plain.predict(p)
            np.testing.assert_array_equal(a.masks, b.masks)
    shared = EmbeddingCache(4)
    SamPredictor(h, adapter="lora", encoder=enc, cache=shared).set_image(make_frame(seed=2))
    assert SamPredictor(h, adapter="lora", cache=shared).set_image(make_frame(seed=2))["cache_hit"]
    with pytest.raises(ModelError, match="adapter"):
        SamPredictor(h, adapter=None, encoder=enc)

"""Fixtures of the training tests: tiny configs on the built-in toy domain and a random sam-tiny."""

from __future__ import annotations

import pytest
import torch

from backend.training.config import AdapterConfig, DepthConfig, FinetuneConfig, PromptConfig


def tiny_config(workspace, **kw) -> FinetuneConfig:
    """A FinetuneConfig that trains in about a second: random sam-tiny at a 128 px input (its position embeddings
    interpolated, as `--image-size` does; pass image_size=None for its own 384 px), 4 toy frames, 2 prompts per
    image. What these tests check (resume, curves, hooks, artifacts) does not depend on the input size; at 128 px a
    step costs about a ninth of one at 384 px."""
    base = dict(workspace=str(workspace), weights="random", dataset="toy:4", steps=3, warmup=1, batch_images=1,
                max_val_frames=2, ckpt_every=100, prompts=PromptConfig(prompts_per_image=2, correction_prob=0.5),
                image_size=128)
    base.update(kw)
    return FinetuneConfig(**base)


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def depth_run(tmp_path_factory):
    """A finished LoRA + depth-fusion run folder (shared read-only)."""
    from backend.training.trainer import finetune

    torch.set_num_threads(1)
    # at sam-tiny's own 384 px: the run-folder tests attach it to a model built at the registry's size
    cfg = tiny_config(tmp_path_factory.mktemp("ws"), run_name="lora-depth", image_size=None,
                      adapter=AdapterConfig(method="lora", rank=4), depth=DepthConfig(enabled=True, width=8))
    return finetune(cfg)

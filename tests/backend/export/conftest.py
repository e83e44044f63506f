"""Fixtures of the export tests: demo-domain frames and export folders, made once per test session.

The shipped adapters all sit on one sam-tiny (one base load), each exported from it (the encoder check is skipped:
the parity tests compare the runtime's masks with the torch predictor's instead).
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from backend.data import open_dataset
from backend.export.exporter import export_handle
from backend.models.loading import attach_run, load_model

ADAPTERS = Path(__file__).resolve().parents[3] / "backend" / "models" / "weights" / "adapters"
SHIPPED = ("lora", "repsam-rgb", "repsam")  # repsam is the depth-fusion run


@pytest.fixture(scope="session")
def demo_frames(tmp_path_factory):
    """Test-split frames of two demo domains, one each (the demo generator at 320x240 keeps it cheap)."""
    from backend.data.synthetic.generate import generate

    frames = []
    root = tmp_path_factory.mktemp("demo")
    for domain in ("clutter", "transparent"):
        ds = open_dataset(generate(domain, 3, root / domain, seed=0, width=320, height=240),
                          split="test")
        frames.append(ds[0])
    return frames


@pytest.fixture(scope="session")
def shipped_handle():
    """sam-tiny with every shipped adapter (and the depth run's fusion head) attached."""
    torch.set_num_threads(1)
    h = load_model("sam-tiny")
    for name in SHIPPED:
        attach_run(h, ADAPTERS / name)
    return h


@pytest.fixture(scope="session")
def exports(shipped_handle, tmp_path_factory):
    """{adapter or "zero-shot": export folder}, exported lazily on first use."""
    root = tmp_path_factory.mktemp("exports")
    done: dict[str, Path] = {}

    def get(name: str) -> Path:
        if name not in done:
            adapter = None if name == "zero-shot" else name
            fusion = name if name in shipped_handle.fusions else None
            done[name] = export_handle(shipped_handle, root / name, adapter=adapter, fusion=fusion,
                                       run=None if adapter is None else ADAPTERS / name, check_encoder=False).out
        return done[name]

    return get

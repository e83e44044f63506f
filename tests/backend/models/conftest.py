"""Fixtures of the model tests (builders live in sam_builders.py)."""

from __future__ import annotations

import pytest
import torch

from tests.backend.models.sam_builders import TINY_META, build_meta_sam, make_frame
from tests.helpers import random_sam_tiny


@pytest.fixture(scope="session")
def tiny():
    """A random-init sam-tiny (seeded), shared read-only by the tests that don't attach adapters."""
    return random_sam_tiny(0)


@pytest.fixture(scope="session")
def meta_sam():
    torch.set_num_threads(1)
    return build_meta_sam(**TINY_META)


@pytest.fixture
def frame():
    return make_frame()



"""Fixtures of the study tests: each test runs torch on one thread (the suites' cells do, and the machine is shared)."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)

"""Shared pytest setup: keep numeric libraries to one thread (the test machine has 2 shared cores)."""

import os
import sys

os.environ.setdefault("OMP_NUM_THREADS", "1")


def pytest_configure(config):
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


def pytest_runtest_setup(item):
    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() != 1:
        torch.set_num_threads(1)

"""Shared pytest setup: keep numeric libraries to one thread (the test machine has 2 shared cores), and the
`--cpu-report DIR` option: CPU seconds per test (this process and the processes it waited for), one JSON line per
test in DIR/cpu-<xdist worker>.jsonl; `python scripts/test_cpu.py DIR` sums them (docs/maintaining.md)."""

import json
import os
import resource
import sys
import time
from pathlib import Path

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")


def pytest_addoption(parser):
    parser.addoption("--cpu-report", default=None, metavar="DIR",
                     help="write each test's CPU seconds (self + waited-for children) to DIR/cpu-<worker>.jsonl")


def pytest_configure(config):
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


def pytest_runtest_setup(item):
    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() != 1:
        torch.set_num_threads(1)


def _cpu_seconds() -> tuple[float, float]:
    """(this process's user+sys s, its reaped children's user+sys s)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime, kids.ru_utime + kids.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    out = item.config.getoption("--cpu-report")
    if not out:
        yield
        return
    (s0, c0), t0 = _cpu_seconds(), time.monotonic()
    yield
    (s1, c1), t1 = _cpu_seconds(), time.monotonic()
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    Path(out).mkdir(parents=True, exist_ok=True)
    with open(Path(out) / f"cpu-{worker}.jsonl", "a") as f:  # one line per test; appends are whole lines
        f.write(json.dumps({"test": item.nodeid, "self_s": round(s1 - s0, 3), "children_s": round(c1 - c0, 3),
                            "wall_s": round(t1 - t0, 3), "worker": worker}) + "\n")

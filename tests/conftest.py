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


# The files that take longest (their summed durations in a fresh clone's `make test` on 2 cores, longest first),
# collected first. `make test` hands whole files to its pytest-xdist workers (--dist loadfile) in collection order:
# with the long files dealt out first, the run ends on short ones instead of one worker finishing a long file while
# the other waits (longest-processing-time-first scheduling). Only the order changes; a file missing here, or one
# renamed, runs in its usual place.
LONGEST_FIRST = (
    "tests/backend/export/test_parity.py",
    "tests/backend/study/test_suite_jobs.py",
    "tests/e2e/test_studio_browser.py",
    "tests/backend/training/test_pretrain.py",
    "tests/backend/models/test_hq_sam.py",
    "tests/e2e/test_effort_browser.py",
    "tests/backend/models/test_everything.py",
    "tests/backend/grasping/test_sharded.py",
    "tests/backend/analysis/test_cli.py",
    "tests/test_bench_effort.py",
    "tests/e2e/test_sequence_browser.py",
    "tests/e2e/test_unlabelled_browser.py",
    "tests/backend/analysis/test_calibration.py",
    "tests/e2e/test_first_click_browser.py",
    "tests/backend/models/test_mobile_sam_uses.py",
    "tests/backend/study/test_experiments.py",
    "tests/repsam_ui/test_everything.py",
    "tests/backend/export/test_runtime_torch_free.py",
)


def pytest_collection_modifyitems(session, config, items):
    rank = {path: i for i, path in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid.split("::", 1)[0], len(rank)))  # stable: the rest keep order

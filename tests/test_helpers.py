"""The shared test helpers do what the suite relies on: one load per shared base, a base changed by a test is not
handed to the next, and polling gives up with a message."""

from __future__ import annotations

import threading

import pytest
from peft import LoraConfig

from tests.helpers import SharedModels, random_sam_tiny, wait_until


def test_a_shared_base_loads_once_and_one_with_a_foreign_adapter_is_dropped():
    shared, loaded = SharedModels(), []

    def load(name):
        loaded.append(name)
        return random_sam_tiny(0), threading.Lock()

    first, lock = shared.base("sam-tiny", load)
    assert shared.base("sam-tiny", load) == (first, lock) and loaded == ["sam-tiny"] and shared.loads == 1
    shared.release()  # nothing but the base: kept
    assert shared.base("sam-tiny", load)[0] is first
    first.add_adapter("run:mine", LoraConfig(r=2, target_modules=["qkv"]))  # what a test's own run attaches
    shared.release()
    again, _ = shared.base("sam-tiny", load)
    assert again is not first and again.adapters == [] and shared.loads == 2


def test_wait_until_returns_the_value_or_names_what_it_waited_for():
    calls = []
    assert wait_until(lambda: calls.append(1) or len(calls) >= 3, interval=0.001) is True and len(calls) == 3
    with pytest.raises(AssertionError, match="timed out after 0.05 s waiting for the moon"):
        wait_until(lambda: False, timeout=0.05, interval=0.01, what="the moon")

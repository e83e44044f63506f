"""The torch threads interactive work gets (`backend.facade.interactive.interactive_threads`)."""

from __future__ import annotations

from backend.facade.interactive import interactive_threads


def test_every_core_when_free_half_with_a_job_one_when_oversubscribed():
    assert interactive_threads(2, job_running=False, load=0.5) == 2
    assert interactive_threads(8, job_running=True, load=2.0) == 4
    assert interactive_threads(1, job_running=True, load=0.0) == 1
    assert interactive_threads(2, job_running=False, load=3.0) == 2  # our own two threads and one more
    assert interactive_threads(2, job_running=False, load=4.5) == 2  # the studio's own busy clicks reach 3-3.5
    assert interactive_threads(2, job_running=False, load=5.5) == 1
    assert interactive_threads(2, job_running=False, load=16.0) == 1  # threads would wait on each other
    assert interactive_threads(16, job_running=False, load=12.0) == 16

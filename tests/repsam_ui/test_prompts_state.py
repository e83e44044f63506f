"""Prompt editing with undo, colour helpers, the coalescing runner and the event log."""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from backend.errors import PromptError
from repsam_ui import colors
from repsam_ui.compare_panel import compose_columns
from repsam_ui.prompts import PromptSet
from repsam_ui.state import EventLog, LatestRunner


def test_prompt_edits_undo_and_clear():
    p = PromptSet(160, 120)
    assert p.is_empty and not p.undo()
    p.add_point(10, 20)
    p.add_point(500, -3, positive=False)  # clamped into the image
    p.set_box((50, 60, 5, 6))  # corners in any order
    assert p.points == [(10.0, 20.0), (159.0, 0.0)] and p.labels == [1, 0]
    assert p.box == (5.0, 6.0, 50.0, 60.0)
    assert p.describe() == "1 positive, 1 negative, box"
    pr = p.to_prompt()
    assert pr.points.shape == (2, 2) and list(pr.labels) == [1, 0] and list(pr.box) == [5, 6, 50, 60]
    pr.validate((120, 160))
    p.clear()
    assert p.is_empty
    assert p.undo() and p.box is not None and len(p.points) == 2
    assert p.undo() and p.box is None
    assert p.undo() and p.points == [(10.0, 20.0)]
    assert p.undo() and p.is_empty


def test_empty_prompt_is_refused_by_the_engine_type():
    with pytest.raises(PromptError, match="empty"):
        PromptSet(10, 10).to_prompt().validate((10, 10))


def test_colour_helpers_shapes_and_meaning():
    z = np.array([0.0, 0.5, 1.0, 2.0])
    c = colors.colorize_depth(z)
    assert c.shape == (4, 3) and c.dtype == np.uint8 and (c[0] == 0).all()
    assert c[1, 0] > c[3, 0] and c[3, 2] > c[1, 2]  # near is warm, far is cool
    inst = colors.colorize_instances(np.array([0, 1, 2, 1]))
    assert (inst[1] == inst[3]).all() and not (inst[1] == inst[2]).all()
    votes = np.array([0, 1, 2])
    d = colors.colorize_disagreement(np.full((3, 3), 100, np.uint8), votes, 2)
    assert d[1, 0] > 200 and d[1, 1] < 100  # disagreement is red
    assert d[2, 1] > d[2, 0]  # agreement is green
    img = np.zeros((20, 30, 3), np.uint8)
    m = np.zeros((20, 30), bool)
    m[5:10, 5:15] = True
    o = colors.overlay_mask(img, m, (255, 0, 0))
    assert o[7, 10, 0] > 100 and o[0, 0].sum() == 0
    marked = colors.draw_prompt(img, np.array([[3.0, 3.0]]), np.array([1]), box=(10, 10, 20, 15))
    assert marked[3, 3, 1] > 200 and marked[10, 15].sum() == 765
    grid = compose_columns([img, img, img, img], ["a", "b", "c", "d"], tile_width=60)
    assert grid.shape[1] == 3 * 60 + 2 * 4 and grid.shape[0] > 2 * 40


def test_latest_runner_coalesces_and_reports_errors():
    pool = ThreadPoolExecutor(2)
    errors, ran = [], []
    gate = threading.Event()
    r = LatestRunner(pool, on_error=errors.append)
    r.submit(lambda: (gate.wait(5), ran.append(0)))
    for i in range(1, 6):
        r.submit(lambda i=i: ran.append(i))  # only the newest waiting one survives
    r.submit(lambda: 1 / 0)
    r.submit(lambda: ran.append(99))
    gate.set()
    assert r.wait_idle(5)
    assert ran == [0, 99] and not errors
    r.submit(lambda: 1 / 0)
    assert r.wait_idle(5)
    assert len(errors) == 1 and isinstance(errors[0], ZeroDivisionError)
    pool.shutdown()


def test_event_log_waits_without_sleeping():
    log = EventLog()
    t = threading.Timer(0.05, lambda: log.record(7, "masks", n=2))
    t.start()
    t0 = time.monotonic()
    ev = log.wait("masks", client_id=7, timeout=5)
    assert ev.data == {"n": 2} and time.monotonic() - t0 < 2
    with pytest.raises(TimeoutError, match="masks"):
        log.wait("masks", after=ev.seq, timeout=0.05)

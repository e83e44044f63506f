"""`python app.py`: the command line, and a real start that prints its URL and serves the page."""

from __future__ import annotations

import os
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

import app

ROOT = Path(__file__).resolve().parents[2]


def test_defaults_and_repeatable_models():
    a = app.parse_args([])
    assert (a.host, a.port, a.no_worker) == ("127.0.0.1", 8080, False)
    assert a.data_root == Path("datasets") and a.workspace == Path("sessions") and a.model is None
    a = app.parse_args(["--model", "sam-tiny", "--model", "/x/sam_vit_b.pth", "--port", "0", "--no-worker"])
    assert a.model == ["sam-tiny", "/x/sam_vit_b.pth"] and a.port == 0 and a.no_worker


def test_a_remote_host_needs_allow_remote_and_warns():
    assert app.check_host("127.0.0.1", False) is None and app.check_host("localhost", False) is None
    with pytest.raises(SystemExit, match="--allow-remote"):
        app.check_host("0.0.0.0", False)
    assert "no authentication" in app.check_host("0.0.0.0", True)
    out = subprocess.run([sys.executable, "app.py", "--host", "0.0.0.0", "--no-demo", "--no-worker"], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode != 0 and "no authentication" in out.stderr and "--allow-remote" in out.stderr


def test_help_lists_the_options():
    out = subprocess.run([sys.executable, "app.py", "--help"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0
    for opt in ("--data-root", "--workspace", "--model", "--host", "--port", "--no-worker", "--allow-remote"):
        assert opt in out.stdout


def test_starts_prints_the_url_and_serves(tmp_path, data_root):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    p = subprocess.Popen([sys.executable, "app.py", "--data-root", str(data_root), "--workspace", str(tmp_path / "ws"),
                          "--port", "0", "--no-worker", "--no-demo"], cwd=ROOT, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True, env=env)
    try:
        url, deadline = None, time.monotonic() + 60
        while url is None and time.monotonic() < deadline:
            line = p.stdout.readline()
            if not line:
                break
            if "RepSAM Studio ready:" in line:
                url = line.split("ready:")[1].strip()
        assert url and url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(url, timeout=10) as r:
            assert r.status == 200 and b"<html" in r.read(2000).lower()
    finally:
        p.terminate()
        p.wait(timeout=20)
    assert p.returncode == 0


EXIT_NOW = """
import sys, threading, time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import app

out = Path(sys.argv[1])
threading.Thread(target=lambda: (time.sleep(0.3), (out / "short").write_text("done"))).start()
pool = ThreadPoolExecutor(1)  # like the engine's embedding pool: the interpreter joins its threads at exit
pool.submit(lambda: (time.sleep(120), (out / "long").write_text("done")))
app.exit_now(3, grace_s=1.0)
"""


def test_exit_waits_for_background_work_only_for_its_grace(tmp_path):
    """`app.exit_now`: work that ends within the grace is finished (a thread's file is written), work still running
    after it (a model load or an embedding of a warm start on a loaded machine: minutes) does not hold up the exit."""
    t0 = time.monotonic()
    out = subprocess.run([sys.executable, "-c", EXIT_NOW, str(tmp_path)], cwd=ROOT, capture_output=True, text=True,
                         timeout=110)
    elapsed = time.monotonic() - t0
    assert out.returncode == 3, out.stderr
    assert elapsed < 60, elapsed  # the 120 s job was not waited for
    assert (tmp_path / "short").read_text() == "done" and not (tmp_path / "long").exists()
    assert "without waiting for the background work" in out.stderr

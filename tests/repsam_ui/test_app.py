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

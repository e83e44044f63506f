"""Benchmark of the studio's interactive path on 640x480 frames, as the server sees it (issue #25).

    .venv/bin/python bench/bench_studio.py      # prints a table, writes bench/results/bench_studio.json

Measured, with the 3 default models (sam-tiny zero-shot, + shipped LoRA, + shipped RepSAM):
- newcomer: the studio started as app.py starts it (engine, warm start, server; Python's imports timed apart in
  a fresh interpreter), a page opened, one click on an object 5 s after the cloud is sent -> masks shown;
- frame open -> "all embeddings ready" for the 3 models (the tab prefetches them), on frames never seen;
- first click on a newly opened frame, 5 s after it opens; later clicks on a frame already seen (cached);
- after a restart on the same workspace (the on-disk embedding cache): frame open -> embeddings ready, first click.
Every latency is also given as a ratio to the cached click's median in the same run (the goal: a first click
within 1.5x a cached click). A real studio and engine; the "browser" is a websocket client speaking viser's
protocol (no rendering), so the numbers are server-side latencies. Run it on an otherwise idle machine: the load
average before and after is recorded with the CPU name.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import viser  # noqa: E402

import app  # noqa: E402
from bench._common import machine_info, write_result  # noqa: E402
from bench._common import cpu_name  # noqa: E402
from backend.data.synthetic import generate  # noqa: E402
from repsam_ui import picking  # noqa: E402
from repsam_ui.scene_panel import CAMERA_WXYZ  # noqa: E402
from repsam_ui.server import Studio, StudioConfig  # noqa: E402
from tests.repsam_ui.fake_browser import FakeBrowser  # noqa: E402


def _stats(xs: list[float]) -> dict:
    xs = sorted(xs)
    if not xs:
        return {"n": 0}
    return {"n": len(xs), "p50_ms": statistics.median(xs), "p95_ms": float(np.percentile(xs, 95)),
            "min_ms": xs[0], "max_ms": xs[-1]}


def _object_ray(ui, k: int):
    st = ui.state
    px = st.cloud.pixels
    on = np.flatnonzero(st.frame.instances[px[:, 1], px[:, 0]] > 0)
    i = int(on[(k * 7919) % len(on)]) if len(on) else k
    return picking.quat_to_matrix(CAMERA_WXYZ) @ st.cloud.points[i].astype(np.float64)


class Session:
    """A studio started as app.py does it, with one fake browser tab."""

    def __init__(self, data: Path, ws: Path, *, max_points: int) -> None:
        self.t0 = time.perf_counter()
        args = app.parse_args(["--data-root", str(data), "--workspace", str(ws), "--no-worker", "--no-demo",
                               "--port", "0"])
        self.engine = app.build_engine(args)
        self.engine.warm_up()
        self.studio = Studio(self.engine, port=0, config=StudioConfig(max_display_points=max_points))
        self.events = self.studio.events
        self.browser = FakeBrowser(self.studio.port)
        ev = self.events.wait("connected", timeout=120)
        self.cid = ev.client_id
        self.cloud = self.events.wait("cloud_sent", client_id=self.cid, timeout=120)
        self.t_cloud = time.perf_counter()
        self.ui = self.studio.clients[self.cid]

    def click(self, k: int, *, clear: bool) -> dict:
        after = self.events.last_seq
        if clear:
            self.browser.set_value(self.ui.scene.clear_btn, True)
        self.browser.click_scene((0, 0, 0), _object_ray(self.ui, k))
        return self.events.wait("masks", client_id=self.cid, after=after, timeout=300,
                                where=lambda e: bool(e.data["models"])).data

    def open(self, dataset: str, index: int) -> tuple[float, dict, float]:
        """Open a frame; (time it was asked, its cloud_sent event data, ms until its embeddings were ready)."""
        after = self.events.last_seq
        t, wall = time.perf_counter(), time.time()
        if self.ui.state.dataset != dataset:
            self.browser.set_value(self.ui.scene.dataset, dataset)
            ev = self.events.wait("cloud_sent", client_id=self.cid, after=after, timeout=120)
            if ev.data["index"] != index:
                after, t, wall = self.events.last_seq, time.perf_counter(), time.time()
                self.browser.set_value(self.ui.scene.frame, index)
        else:
            self.browser.set_value(self.ui.scene.frame, index)
        cloud = self.events.wait("cloud_sent", client_id=self.cid, after=after, timeout=120,
                                 where=lambda e: e.data["dataset"] == dataset and e.data["index"] == index)
        ready = self.events.wait("embeddings_ready", client_id=self.cid, after=after, timeout=300,
                                 where=lambda e: e.data["index"] == index)
        return t, cloud.data, (ready.time - wall) * 1000

    def close(self) -> None:
        self.browser.close()
        self.studio.stop()
        self.engine.close()


def import_seconds() -> float:
    """Seconds a fresh interpreter takes to import app.py (torch, transformers, viser): part of a cold start."""
    code = "import time; t = time.perf_counter(); import app, backend.models.loading; print(time.perf_counter() - t)"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    return float(out.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=4, help="new frames opened (each 5 s + clicks)")
    ap.add_argument("--clicks", type=int, default=8, help="clicks per frame (the first one is the first click)")
    ap.add_argument("--wait", type=float, default=5.0, help="seconds between a frame opening and its first click")
    ap.add_argument("--max-points", type=int, default=200_000, help="StudioConfig.max_display_points")
    a = ap.parse_args()
    load_before = [round(x, 2) for x in os.getloadavg()]
    tmp = Path(tempfile.mkdtemp(prefix="bench_studio_"))
    data, ws = tmp / "data", tmp / "ws"
    n = 2 * a.frames + 2
    for d in ("clutter", "transparent"):
        generate(d, n, data / d, seed=0, width=640, height=480)
    imports = import_seconds()

    s = Session(data, ws, max_points=a.max_points)
    first, cached, ready, segment = [], [], [], []
    try:
        time.sleep(max(0.0, a.wait - (time.perf_counter() - s.t_cloud)))
        m = s.click(0, clear=False)
        newcomer_ms = (time.perf_counter() - s.t0) * 1000
        newcomer_click_ms = m["click_to_mask_ms"]
        models = list(m["models"])
        for k in range(1, a.clicks):
            cached.append(s.click(k, clear=True)["click_to_mask_ms"])
        ds_names = [d.name for d in s.studio.datasets()]
        for f in range(a.frames):
            ds = ds_names[f % len(ds_names)]
            index = 2 + 2 * (f // len(ds_names))  # never the frame after one opened before (that one is prefetched)
            t, _, ready_ms = s.open(ds, index)
            ready.append(ready_ms)
            time.sleep(max(0.0, a.wait - (time.perf_counter() - t)))
            m = s.click(0, clear=False)
            first.append(m["click_to_mask_ms"])
            segment.append(m["segment_ms"])
            for k in range(1, a.clicks):
                m = s.click(k, clear=True)
                cached.append(m["click_to_mask_ms"])
        seen = (s.ui.state.dataset, s.ui.state.frame_index)
    finally:
        s.close()

    r = Session(data, ws, max_points=a.max_points)  # a restart on the same workspace
    try:
        t, _, restart_ready = r.open(*seen) if (r.ui.state.dataset, r.ui.state.frame_index) != seen else \
            (0.0, None, r.events.wait("embeddings_ready", client_id=r.cid, timeout=300).data["ready_ms"])
        restart_click = r.click(0, clear=False)
    finally:
        r.close()

    c50 = statistics.median(cached)
    ratio = lambda v: v / c50  # noqa: E731
    res = {
        "benchmark": "bench_studio",
        "machine": machine_info(viser=viser.__version__, load_avg_before=load_before),
        "frame_size": [640, 480], "models": models, "wait_s": a.wait,
        "newcomer": {"start_to_first_masks_ms": newcomer_ms, "plus_imports_ms": newcomer_ms + imports * 1000,
                     "imports_s": imports, "click_to_masks_ms": newcomer_click_ms,
                     "ratio_to_cached_click": ratio(newcomer_click_ms)},
        "first_click_new_frame": {**_stats(first), "ratio_p50_to_cached": ratio(statistics.median(first))},
        "cached_click": _stats(cached),
        "frame_open_to_embeddings_ready": {**_stats(ready), "ratio_p50_to_cached": ratio(statistics.median(ready))},
        "after_restart": {"embeddings_ready_ms": restart_ready, "first_click_ms": restart_click["click_to_mask_ms"],
                          "cache_hits": restart_click["cache_hits"]},
        "engine_segment_ms_first_click": _stats(segment),
        "goal_first_click_within_1.5x_cached": ratio(statistics.median(first)) <= 1.5,
    }
    res["machine"]["load_avg_after"] = [round(x, 2) for x in os.getloadavg()]
    path = write_result("bench_studio", res)
    print(f"studio benchmark, 640x480 frames, models {models}, {cpu_name()}, load {load_before} -> "
          f"{res['machine']['load_avg_after']}")
    print(f"{'measure':40s} {'n':>3s} {'p50 ms':>9s} {'p95 ms':>9s} {'x cached':>9s}")
    for key, s_ in (("cached_click", res["cached_click"]), ("first_click_new_frame", res["first_click_new_frame"]),
                    ("frame_open_to_embeddings_ready", res["frame_open_to_embeddings_ready"])):
        print(f"{key:40s} {s_['n']:3d} {s_['p50_ms']:9.1f} {s_['p95_ms']:9.1f} {ratio(s_['p50_ms']):9.2f}")
    nc = res["newcomer"]
    print(f"{'newcomer: start -> first masks':40s} {1:3d} {nc['start_to_first_masks_ms']:9.1f} {'':9s} "
          f"(+{imports:.1f} s imports; its click {nc['click_to_masks_ms']:.0f} ms = "
          f"{nc['ratio_to_cached_click']:.2f}x cached)")
    ar = res["after_restart"]
    print(f"{'after restart: embeddings ready (disk)':40s} {1:3d} {ar['embeddings_ready_ms']:9.1f}")
    print(f"{'after restart: first click':40s} {1:3d} {ar['first_click_ms']:9.1f} {'':9s} {ratio(ar['first_click_ms']):9.2f}")
    print(f"goal (first click <= 1.5x cached): {'met' if res['goal_first_click_within_1.5x_cached'] else 'NOT met'}")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

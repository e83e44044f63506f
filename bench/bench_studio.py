"""Benchmark of the studio's interactive path on 640x480 frames, as the server sees it.

    .venv/bin/python bench/bench_studio.py      # prints a table, writes bench/results/bench_studio.json

- scene switch -> point cloud sent: from the frame slider's update arriving over the websocket to the point
  cloud (and image) being queued for the browser (open, read, back-project, downsample, colour, send);
- click -> masks: from a scene click arriving over the websocket (a ray, as the browser sends it) to every
  selected model's mask being applied to the compare panel and the point cloud; the first click on a frame
  computes the image embeddings, later clicks hit the embedding cache; the very first click of the process also
  loads the models (reported once, apart).
A real studio and engine on synthetic 640x480 frames; the "browser" is a websocket client speaking viser's
protocol (no rendering), so the numbers are server-side latencies.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import viser  # noqa: E402

from backend.api import Engine, EngineConfig  # noqa: E402
from backend.data.synthetic import generate  # noqa: E402
from repsam_ui import picking  # noqa: E402
from repsam_ui.scene_panel import CAMERA_WXYZ  # noqa: E402
from repsam_ui.server import Studio, StudioConfig  # noqa: E402
from tests.repsam_ui.fake_browser import FakeBrowser  # noqa: E402

OUT = ROOT / "bench" / "results" / "bench_studio.json"


def _stats(xs: list[float]) -> dict:
    xs = sorted(xs)
    if not xs:
        return {"n": 0}
    return {"n": len(xs), "median_ms": statistics.median(xs), "p90_ms": xs[min(len(xs) - 1, int(0.9 * len(xs)))],
            "min_ms": xs[0], "max_ms": xs[-1]}


def _object_ray(ui, k: int):
    st = ui.state
    px = st.cloud.pixels
    on = np.flatnonzero(st.frame.instances[px[:, 1], px[:, 0]] > 0)
    i = int(on[(k * 7919) % len(on)]) if len(on) else k
    return picking.quat_to_matrix(CAMERA_WXYZ) @ st.cloud.points[i].astype(np.float64)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=4, help="frames per domain to switch between")
    ap.add_argument("--clicks", type=int, default=8, help="clicks per frame")
    ap.add_argument("--max-points", type=int, default=200_000, help="StudioConfig.max_display_points")
    ap.add_argument("--data", type=Path, default=None, help="use this data root instead of generating one")
    args = ap.parse_args()

    tmp = Path(tempfile.mkdtemp(prefix="bench_studio_"))
    data = args.data
    if data is None:
        data = tmp / "data"
        for d in ("transparent", "clutter"):
            generate(d, args.frames, data / d, seed=0, width=640, height=480)
    eng = Engine(EngineConfig(data_root=data, workspace=tmp / "ws"))
    studio = Studio(eng, port=0, config=StudioConfig(max_display_points=args.max_points))
    b = FakeBrowser(studio.port)
    ev = studio.events.wait("connected", timeout=60)
    cid = ev.client_id
    first = studio.events.wait("cloud_sent", client_id=cid, timeout=120)
    ui = studio.clients[cid]
    has_segment = hasattr(eng, "segment")

    switch, load, points, shown = [], [], [], []
    first_click, cached_click, segment_ms = [], [], []
    cold = None
    try:
        if has_segment:  # the very first click of the process also loads the models
            after = studio.events.last_seq
            b.click_scene((0, 0, 0), _object_ray(ui, 0))
            cold = studio.events.wait("masks", client_id=cid, after=after, timeout=300,
                                      where=lambda e: e.data["models"]).data["click_to_mask_ms"]
        for ds in [d.name for d in studio.datasets()][:2]:
            for idx in range(args.frames):
                after = studio.events.last_seq
                t0 = time.perf_counter()
                if ui.state.dataset != ds:
                    b.set_value(ui.scene.dataset, ds)
                    ev = studio.events.wait("cloud_sent", client_id=cid, after=after, timeout=120,
                                            where=lambda e, ds=ds: e.data["dataset"] == ds)
                    if idx != ev.data["index"]:
                        after = ev.seq
                        t0 = time.perf_counter()
                        b.set_value(ui.scene.frame, idx)
                        ev = studio.events.wait("cloud_sent", client_id=cid, after=after, timeout=120)
                elif ui.state.frame_index != idx:
                    b.set_value(ui.scene.frame, idx)
                    ev = studio.events.wait("cloud_sent", client_id=cid, after=after, timeout=120)
                else:
                    continue
                switch.append((time.perf_counter() - t0) * 1000)
                load.append(ev.data["load_ms"])
                points.append(ev.data["points"])
                shown.append(ev.data["shown"])
                if not has_segment:
                    continue
                for k in range(args.clicks):
                    after = studio.events.last_seq
                    if k:
                        b.set_value(ui.scene.clear_btn, True)  # one fresh click each time
                    b.click_scene((0, 0, 0), _object_ray(ui, k))
                    m = studio.events.wait("masks", client_id=cid, after=after, timeout=300,
                                           where=lambda e: e.data["models"])
                    (first_click if k == 0 else cached_click).append(m.data["click_to_mask_ms"])
                    segment_ms.append(m.data["segment_ms"])
    finally:
        b.close()
        studio.stop()
        eng.close()

    res = {
        "benchmark": "bench_studio",
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "machine": {"platform": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count(),
                    "viser": viser.__version__, "load_avg": os.getloadavg()},
        "frame_size": [640, 480],
        "models": list(ui.state.selected_models),
        "points_per_frame_mean": float(np.mean(points)) if points else None,
        "points_shown_mean": float(np.mean(shown)) if shown else None,
        "first_load_total_ms": first.data["total_ms"],
        "scene_switch_to_cloud_sent": _stats(switch),
        "frame_read_ms": _stats(load),
        "click_to_mask_cold_start_ms": cold,
        "click_to_mask_first_click": _stats(first_click),
        "click_to_mask_cached": _stats(cached_click),
        "engine_segment_ms": _stats(segment_ms),
        "note": None if has_segment else "engine.segment is not in backend.api yet: no click-to-mask numbers",
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(res, indent=1))
    print(f"studio benchmark, 640x480 frames, {res['points_per_frame_mean'] or 0:,.0f} points/frame "
          f"({res['points_shown_mean'] or 0:,.0f} shown), models {res['models']}")
    print(f"{'measure':34s} {'n':>4s} {'median ms':>10s} {'p90 ms':>9s} {'max ms':>9s}")
    for key in ("scene_switch_to_cloud_sent", "frame_read_ms", "click_to_mask_first_click", "click_to_mask_cached",
                "engine_segment_ms"):
        s = res[key]
        if s["n"]:
            print(f"{key:34s} {s['n']:4d} {s['median_ms']:10.1f} {s['p90_ms']:9.1f} {s['max_ms']:9.1f}")
        else:
            print(f"{key:34s} {0:4d} {'-':>10s} {'-':>9s} {'-':>9s}")
    if cold is not None:
        print(f"{'click_to_mask_cold_start':34s} {1:4d} {cold:10.1f}   (first click of the process: loads the models)")
    if res["note"]:
        print("note:", res["note"])
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The path of one studio click, traced: which project functions it crosses from the click handler to the viewport
panels, and how often it overlays a mask or calls the engine (issue #38, part 3).

    .venv/bin/python bench/bench_click_path.py   # prints the chain and counts; writes bench/results/bench_click_path.json

A real studio and engine (sam-tiny, its shipped LoRA and RepSAM) on one 640x480 synthetic frame, a websocket
client, a profiler on every thread the click crosses (tests/repsam_ui/click_trace.py); cached clicks (the
embeddings are ready), each after a clear. Counts are per click. The profiler slows the code it watches, so this
script reports no latency: `bench/bench_studio.py` does.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from bench._common import cpu_name, machine_info, write_result  # noqa: E402
from backend.api import Engine, EngineConfig  # noqa: E402
from backend.data.synthetic import generate  # noqa: E402
from repsam_ui import picking  # noqa: E402
from repsam_ui.scene_panel import CAMERA_WXYZ  # noqa: E402
from repsam_ui.server import Studio, StudioConfig  # noqa: E402
from tests.repsam_ui.click_trace import ClickTrace  # noqa: E402
from tests.repsam_ui.fake_browser import FakeBrowser  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clicks", type=int, default=3, help="cached clicks traced")
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_click_path_"))
    generate("clutter", 1, tmp / "data" / "clutter", seed=0, width=640, height=480)
    trace = ClickTrace()
    trace.start()
    engine = Engine(EngineConfig(data_root=tmp / "data", workspace=tmp / "ws"))
    studio = Studio(engine, port=0, config=StudioConfig(max_display_points=200_000))
    b = FakeBrowser(studio.port)
    per_click = []
    try:
        ev = studio.events
        cid = ev.wait("connected", timeout=120).client_id
        ev.wait("embeddings_ready", client_id=cid, timeout=600)
        ui = studio.clients[cid]
        st = ui.state
        px = st.cloud.pixels
        on = np.flatnonzero(st.frame.instances[px[:, 1], px[:, 0]] > 0)
        for k in range(a.clicks):
            after = ev.last_seq
            b.set_value(ui.scene.clear_btn, True)
            ev.wait("prompt", client_id=cid, after=after, timeout=120)
            time.sleep(1.0)  # the clear's own redraw (not traced)
            trace.reset()
            after = ev.last_seq
            trace.recording = True
            point = st.cloud.points[on[(k * 7919) % len(on)]].astype(np.float64)
            b.click_scene((0, 0, 0), picking.quat_to_matrix(CAMERA_WXYZ) @ point)
            masks = ev.wait("masks", client_id=cid, after=after, timeout=600)
            trace.recording = False
            per_click.append({"chain": trace.chain, "hops": len(set(trace.chain)),
                              "overlay_mask": trace.count("colors.overlay_mask"),
                              "score_mask": trace.count(".score_mask"),
                              "segment": trace.count("InteractiveMixin.segment"), "models": masks.data["models"]})
    finally:
        trace.stop()
        b.close()
        studio.stop()
        engine.close()
    first = per_click[0]
    res = {"benchmark": "bench_click_path", "machine": machine_info(), "frame_size": [640, 480],
           "models": first["models"], "clicks": per_click, "hops": first["hops"], "chain": first["chain"]}
    path = write_result("bench_click_path", res)
    print(f"click path, 640x480, models {first['models']}, {cpu_name()}")
    for i, f in enumerate(first["chain"], 1):
        print(f"{i:3d}  {f}")
    print(f"{'click':>5s} {'hops':>5s} {'overlay_mask':>13s} {'score_mask':>11s} {'segment':>8s}")
    for i, c in enumerate(per_click, 1):
        print(f"{i:5d} {c['hops']:5d} {c['overlay_mask']:13d} {c['score_mask']:11d} {c['segment']:8d}")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

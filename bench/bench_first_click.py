"""The first click as a newcomer meets it: `python app.py` started, the page opened in real Chromium, one click.

    .venv/bin/python bench/bench_first_click.py            # prints a table, writes bench/results/bench_first_click.json
    .venv/bin/python bench/bench_first_click.py --runs 2   # two fresh starts, both kept in the JSON

Per run, with a fresh workspace (no embedding cached: a newcomer's first start; the demo data already generated,
as `make run` leaves it after its first start):
1. headless Chromium is started first (a user's browser is already open), then `python app.py --workspace <fresh>
   --port 0` as a subprocess (the last step of `make run`; its defaults otherwise: the demo data, sam-tiny and
   the shipped adapters, a job worker);
2. the page is opened the moment the URL prints;
3. "the page can take a click" once the canvas is there, viser has told the page that the studio listens for
   scene clicks, the point cloud is mounted and the browser's camera has stopped moving (three polls 150 ms apart
   agree): then one left click on the largest object of the default frame (its deepest interior pixel, projected
   through the browser's own camera);
4. "the masks are shown" when every viewport panel (`/compare/<model>`, one per compared model, and the ground
   truth) and the scene image carry a texture decoded after the click, and the browser has painted the frame
   after that (two animation frames); timed inside the page from the click's pointerdown;
5. the same click again after "Clear prompts" (the frame's embeddings are cached now: the like-for-like
   reference, `--repeats` times, median), then a corrective click on the first model's panel (a click on a panel
   is a click on that pixel; the panels update in place).
Reported: start -> URL printed, URL -> clickable, the first click, the cached click, their ratio (goal <= 1.5),
the corrective click. Numbers from a shared 2-core machine vary run to run: the load average is recorded.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from backend.api import Engine, EngineConfig  # noqa: E402  (torch-free)
from bench._common import cpu_name, machine_info, write_result  # noqa: E402
from repsam_ui.startup import default_dataset  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
CHROME_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--use-gl=angle", "--use-angle=swiftshader",
               "--enable-unsafe-swiftshader"]

# Installed in the page: click time, and when every panel and the scene image show a texture newer than the click.
PROBE_JS = """() => {
  if (window.__fc) return;
  const fc = window.__fc = {down: null, shown: null, attached: null, before: new Set(), poll: null, panels: [],
                            arrivals: {}, long: [], frames: []};
  window.addEventListener('pointerdown', () => { fc.down = performance.now(); }, true);
  // where the browser's time goes: main-thread tasks over 50 ms, and every animation frame's timestamp
  try { new PerformanceObserver(l => { for (const e of l.getEntries()) fc.long.push([e.startTime, e.duration]); })
          .observe({type: 'longtask', buffered: false}); } catch (e) {}
  const frame = (t) => { fc.frames.push(t); if (fc.frames.length < 5000) requestAnimationFrame(frame); };
  fc.textures = () => {
    const m = window.__viserMutable, out = {};
    if (!m) return out;
    for (const [name, node] of Object.entries(m.nodeRefFromName)) {
      if (!node || !(name.startsWith('/compare/') || name === '/rgbd_cam/image')) continue;
      let map = null;
      node.traverse(o => { if (o.isMesh && o.material && o.material.map) map = o.material.map; });
      out[name] = map;
    }
    return out;
  };
  fc.arm = (minPanels) => {
    clearInterval(fc.poll);
    fc.before = new Set(Object.values(fc.textures()).filter(Boolean));
    fc.down = fc.shown = fc.attached = null;
    fc.arrivals = {}; fc.long = []; fc.frames = [];
    requestAnimationFrame(frame);
    const fresh = (t) => !!t && !fc.before.has(t);
    fc.poll = setInterval(() => {
      const t = fc.textures();
      for (const k of Object.keys(t)) if (fresh(t[k]) && !(k in fc.arrivals)) fc.arrivals[k] = performance.now();
      const panels = Object.keys(t).filter(k => k.startsWith('/compare/'));
      if (fc.down === null || panels.length < minPanels || !panels.every(k => fresh(t[k]))
          || !fresh(t['/rgbd_cam/image'])) return;
      clearInterval(fc.poll);
      fc.attached = performance.now();
      fc.panels = panels.sort();
      requestAnimationFrame(() => requestAnimationFrame(() => { fc.shown = performance.now(); }));
    }, 10);
  };
}"""

CLICKABLE_JS = """() => {
  const m = window.__viserMutable;
  return !!(m && m.canvas && m.camera && window.__viserPointer && window.__viserPointer.hasSceneClickFilter()
            && m.nodeRefFromName['/rgbd_cam/points'] && m.nodeRefFromName['/rgbd_cam']);
}"""

CAMERA_JS = """() => { const c = window.__viserMutable.camera;
  return [...c.position.toArray(), ...c.quaternion.toArray(), c.fov, c.aspect].map(v => Math.round(v * 1e4)); }"""

PROJECT_JS = """(p) => {
  const m = window.__viserMutable, node = m.nodeRefFromName['/rgbd_cam'], cam = m.camera;
  node.updateWorldMatrix(true, false); cam.updateMatrixWorld();
  const v = new node.position.constructor(p[0], p[1], p[2]).applyMatrix4(node.matrixWorld).project(cam);
  const r = m.canvas.getBoundingClientRect();
  return {x: r.left + (v.x + 1) / 2 * r.width, y: r.top + (1 - v.y) / 2 * r.height, inside: Math.abs(v.x) < 1
          && Math.abs(v.y) < 1 && v.z < 1};
}"""

# page (x, y) of frame pixel (u, v) on a panel: the panel texture is a label band over the frame scaled by f.
PANEL_JS = """([name, u, v, W, H]) => {
  const m = window.__viserMutable, node = m.nodeRefFromName[name], cam = m.camera;
  let mesh = null;
  node.traverse(o => { if (o.isMesh && o.material && o.material.map) mesh = o; });
  const img = mesh.material.map.image, tw = img.width, th = img.height, f = tw / W, band = th - H * f;
  const g = mesh.geometry.parameters, px = (u + 0.5) * f, py = band + (v + 0.5) * f;
  mesh.updateWorldMatrix(true, false); cam.updateMatrixWorld();
  const p = new node.position.constructor((px / tw - 0.5) * g.width, (0.5 - py / th) * g.height, 0);
  const s = p.applyMatrix4(mesh.matrixWorld).project(cam), r = m.canvas.getBoundingClientRect();
  return {x: r.left + (s.x + 1) / 2 * r.width, y: r.top + (1 - s.y) / 2 * r.height,
          inside: Math.abs(s.x) < 1 && Math.abs(s.y) < 1};
}"""


def object_target(data_root: Path) -> dict:
    """The default frame (as a tab opens it) and its largest object's deepest interior pixel with valid depth:
    the pixel, its point in the camera frame (metres) and the dataset name."""
    with tempfile.TemporaryDirectory() as ws:
        eng = Engine(EngineConfig(data_root=data_root, workspace=Path(ws)))
        name = default_dataset([d.name for d in eng.list_datasets()])
        if name is None:
            raise SystemExit(f"no dataset under {data_root}: run `make demo` (or app.py once) first")
        f = eng.frame(name, 0)
        eng.close()
    ids, counts = np.unique(f.instances[f.instances > 0], return_counts=True)
    k = int(ids[np.argmax(counts)])
    inside = ((f.instances == k) & (f.depth > 0)).astype(np.uint8)
    dist = cv2.distanceTransform(inside, cv2.DIST_L2, 5)
    v, u = np.unravel_index(int(np.argmax(dist)), dist.shape)
    z = float(f.depth[v, u])
    K = f.intrinsics
    p = [(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z]
    # a second pixel on the same object (for the corrective click): half way to the object's edge
    d = dist.copy()
    d[max(0, v - 3): v + 4, max(0, u - 3): u + 4] = 0
    ys, xs = np.nonzero((d > 0.5 * dist[v, u]) & (d < 0.8 * dist[v, u]))
    j = int(np.argmin((ys - v) ** 2 + (xs - u) ** 2)) if len(ys) else 0
    u2, v2 = (int(xs[j]), int(ys[j])) if len(ys) else (int(u), int(v))
    return {"dataset": name, "pixel": [int(u), int(v)], "point_m": p, "second_pixel": [u2, v2], "instance": k,
            "size": [int(f.rgb.shape[1]), int(f.rgb.shape[0])]}


class App:
    """`python app.py` in a subprocess; its output read on a thread (the URL line is timed)."""

    def __init__(self, data_root: Path, workspace: Path, extra: list[str]) -> None:
        self.lines: list[tuple[float, str]] = []
        self.url: str | None = None
        self.url_event = threading.Event()
        self.t0 = time.perf_counter()
        self.proc = subprocess.Popen(
            [sys.executable, "app.py", "--data-root", str(data_root), "--workspace", str(workspace), "--port", "0",
             *extra], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env=dict(os.environ, PYTHONUNBUFFERED="1"))
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            t = time.perf_counter() - self.t0
            self.lines.append((t, line.rstrip()))
            if self.url is None and "RepSAM Studio ready:" in line:
                self.url = line.split("ready:", 1)[1].strip()
                self.t_url = t
                self.url_event.set()
        self.url_event.set()

    def stop(self) -> int:
        self.proc.terminate()
        try:
            return self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait(timeout=10)


def _settle_camera(page, *, timeout: float = 60.0) -> None:
    last, same, deadline = None, 0, time.monotonic() + timeout
    while time.monotonic() < deadline:
        now = page.evaluate(CAMERA_JS)
        same = same + 1 if now == last else 0
        if same >= 2:
            return
        last = now
        time.sleep(0.15)


def _timed_click(page, where, *, panels: int, timeout: float, tries: int = 3) -> dict:
    """Arm the probe, click at page coordinates from `where()` (a dict x, y, inside) and wait until the masks are
    shown; a click that hit no point (the studio says so in the page) is repeated after the camera settles."""
    for attempt in range(tries):
        _settle_camera(page)
        xy = where()
        if not xy["inside"]:
            raise RuntimeError(f"the click target is outside the view: {xy}")
        page.evaluate(f"() => window.__fc.arm({panels})")
        page.mouse.click(xy["x"], xy["y"])
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            r = page.evaluate("() => ({down: __fc.down, attached: __fc.attached, shown: __fc.shown, "
                              "panels: __fc.panels, miss: document.body.innerText.includes('No point under that'), "
                              "arrivals: __fc.arrivals, long: __fc.long, frames: __fc.frames})")
            if r["shown"] is not None:
                d = r["down"]
                frames = [t - d for t in r["frames"] if d <= t <= r["shown"]]
                gaps = [b - a for a, b in zip(frames, frames[1:])]
                return {"ms": r["shown"] - d, "textures_ms": r["attached"] - d, "panels": r["panels"],
                        "tries": attempt + 1,
                        # per node: ms from the click until its new texture was attached
                        "arrivals_ms": {k: round(v - d, 1)
                                        for k, v in sorted(r["arrivals"].items(), key=lambda kv: kv[1])},
                        # main-thread tasks over 50 ms that ended after the click: [start ms after it, duration ms]
                        "long_tasks_ms": [[round(a - d, 1), round(b, 1)] for a, b in r["long"] if a + b >= d],
                        "frames": len(frames), "max_frame_gap_ms": round(max(gaps), 1) if gaps else None}
            if r["miss"] and r["attached"] is None:
                break
            time.sleep(0.02)
        else:
            raise TimeoutError(f"no masks within {timeout:.0f} s of the click")
    raise RuntimeError(f"{tries} clicks hit no point of the cloud")


def one_run(browser, data_root: Path, target: dict, a) -> dict:
    ws = Path(tempfile.mkdtemp(prefix="bench_first_click_"))
    page = browser.new_page(viewport={"width": a.width, "height": a.height})
    page.set_default_timeout(a.timeout * 1000)
    app = App(data_root, ws, a.app_args)
    res: dict = {"workspace": "fresh"}
    try:
        if not app.url_event.wait(a.timeout) or app.url is None:
            raise RuntimeError("app.py printed no URL:\n" + "\n".join(s for _, s in app.lines[-20:]))
        res["start_to_url_s"] = app.t_url
        t_url = time.perf_counter()
        page.goto(app.url)
        page.wait_for_function("() => !document.body.innerText.includes('Connecting...')")
        res["url_to_connected_s"] = time.perf_counter() - t_url
        page.evaluate(PROBE_JS)
        page.wait_for_function(CLICKABLE_JS, polling=50)
        _settle_camera(page)
        res["url_to_clickable_s"] = time.perf_counter() - t_url
        body = page.inner_text("body")
        if target["dataset"] not in body:
            raise RuntimeError(f"the page does not show {target['dataset']} (the default frame moved?)")
        point = lambda: page.evaluate(PROJECT_JS, target["point_m"])  # noqa: E731
        first = _timed_click(page, point, panels=a.panels, timeout=a.timeout)
        res["first_click"] = first
        res["start_to_first_masks_s"] = time.perf_counter() - app.t0
        cached = []
        for _ in range(a.repeats):
            page.get_by_role("button", name="Clear prompts").dispatch_event("click")
            page.wait_for_function("() => !Object.keys(window.__viserMutable.nodeRefFromName)"
                                   ".some(k => k.startsWith('/compare/') && window.__viserMutable.nodeRefFromName[k])")
            cached.append(_timed_click(page, point, panels=a.panels, timeout=a.timeout))
        res["cached_clicks"] = cached
        W, H = target["size"]
        model_panel = next(p for p in first["panels"] if not p.endswith("ground-truth"))
        u, v = target["second_pixel"]
        res["corrective_click"] = _timed_click(
            page, lambda: page.evaluate(PANEL_JS, [model_panel, u, v, W, H]), panels=a.panels, timeout=a.timeout)
        res["corrective_click"]["panel"] = model_panel
    finally:
        page.close()
        res["app_returncode"] = app.stop()
        res["app_log_tail"] = [f"{t:7.2f} {s}" for t, s in app.lines[-12:]]
    c50 = statistics.median(c["ms"] for c in res["cached_clicks"])
    res["cached_click_ms"] = c50
    res["first_over_cached"] = res["first_click"]["ms"] / c50
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1, help="fresh starts (each a new app.py and workspace)")
    ap.add_argument("--repeats", type=int, default=3, help="cached clicks per run (median reported)")
    ap.add_argument("--data-root", type=Path, default=ROOT / "datasets", help="app.py --data-root (demo made here)")
    ap.add_argument("--panels", type=int, default=4, help="viewport panels the masks fill (3 models + ground truth)")
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--timeout", type=float, default=240.0, help="seconds any one step may take")
    ap.add_argument("--app-args", nargs=argparse.REMAINDER, default=[], help="further app.py options (last)")
    a = ap.parse_args()
    from playwright.sync_api import sync_playwright

    from backend.data.synthetic import ensure_demo

    t = time.perf_counter()
    ensure_demo(a.data_root / "demo")  # what app.py does on a first start (not timed: once per machine)
    demo_s = time.perf_counter() - t
    target = object_target(a.data_root)
    load_before = [round(x, 2) for x in os.getloadavg()]
    pw = sync_playwright().start()
    browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROME_ARGS)
    runs = []
    try:
        for _ in range(a.runs):
            runs.append(one_run(browser, a.data_root, target, a))
            runs[-1]["load_avg_after"] = [round(x, 2) for x in os.getloadavg()]
    finally:
        browser.close()
        pw.stop()
    res = {"benchmark": "bench_first_click",
           "machine": machine_info(chromium=browser.version, load_avg_before=load_before),
           "viewport": [a.width, a.height], "target": target, "demo_check_s": demo_s, "app_args": a.app_args,
           "runs": runs, "goal_first_within_1.5x_cached": all(r["first_over_cached"] <= 1.5 for r in runs),
           "goal_cached_within_0.5s": all(r["cached_click_ms"] <= 500 for r in runs)}
    res["machine"]["load_avg_after"] = [round(x, 2) for x in os.getloadavg()]
    path = write_result("bench_first_click", res)
    print(f"first click in Chromium from `python app.py`, {cpu_name()}, {target['dataset']} frame 0 "
          f"{target['size'][0]}x{target['size'][1]}, load {load_before} -> {res['machine']['load_avg_after']}")
    print(f"{'run':>3s} {'start->URL s':>12s} {'URL->clickable s':>16s} {'first ms':>9s} {'cached ms':>9s} "
          f"{'first/cached':>12s} {'corrective ms':>13s}")
    for i, r in enumerate(runs):
        print(f"{i + 1:3d} {r['start_to_url_s']:12.2f} {r['url_to_clickable_s']:16.2f} {r['first_click']['ms']:9.0f} "
              f"{r['cached_click_ms']:9.0f} {r['first_over_cached']:12.2f} {r['corrective_click']['ms']:13.0f}")
    print(f"panels: {runs[0]['first_click']['panels']}")
    c = runs[0]["cached_clicks"][-1]
    print(f"last cached click: textures attached at {c['arrivals_ms']} ms after it; {c['frames']} animation frames, "
          f"longest gap {c['max_frame_gap_ms']} ms; main-thread tasks over 50 ms [start, duration]: "
          f"{c['long_tasks_ms']}")
    print(f"goal first <= 1.5x cached: {'met' if res['goal_first_within_1.5x_cached'] else 'NOT met'}; "
          f"cached <= 0.5 s: {'met' if res['goal_cached_within_0.5s'] else 'NOT met'}")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The "Studio interaction" section of docs/results.md: the path of a click (bench/bench_click_path.py), the cached
click against an earlier commit (bench/bench_studio_compare.py) and the first click as a newcomer meets it in
Chromium (bench/bench_first_click.py). Called by scripts/readme_tables.py; reads files only, no torch."""

from __future__ import annotations

import json
import statistics
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parents[1] / "bench" / "results"


def _load(name: str) -> dict[str, Any] | None:
    try:
        d = json.loads((RESULTS / f"{name}.json").read_text())
    except (OSError, ValueError):
        return None
    return d if isinstance(d, dict) else None


def _load_text(m: dict[str, Any]) -> str:
    la = m.get("load_avg_before") or m.get("load_avg") or []
    return f"{m.get('cpu', '?')}, {m.get('cpus', '?')} cores, load {'/'.join(f'{x:.1f}' for x in la) or 'n/a'}"


def click_path() -> list[str]:
    d = _load("bench_click_path")
    if not d:
        return []
    chain = " → ".join(f"`{c.rsplit('.', 2)[-2]}.{c.rsplit('.', 1)[-1]}`" for c in d["chain"])
    per = d["clicks"][0] if isinstance(d.get("clicks"), list) and d["clicks"] else {}
    counts = ", ".join(f"{k} {per[k]}" for k in ("segment", "score_mask", "overlay_mask") if k in per)
    return ["### Click path", "",
            f"A cached click on a {d['frame_size'][0]}x{d['frame_size'][1]} frame with {', '.join(d['models'])}, "
            f"traced by a profiler on every thread it crosses: **{d['hops']} project functions** from the click "
            f"handler to the drawn panels (goal ≤ 8): {chain}. Per click: {counts} (engine calls and mask overlays). "
            f"`{d['command']}` ({_load_text(d['machine'])})."]


def compare() -> list[str]:
    d = _load("bench_studio_compare")
    if not d:
        return []
    rows = ["| round | before (ms p50) | this (ms p50) | this / before |", "|---|---|---|---|"]
    rows += [f"| {i + 1} | {r['before']['cached_click_p50_ms']:,.0f} | {r['this']['cached_click_p50_ms']:,.0f} | "
             f"{r['ratio_cached_p50']:.2f}× |" for i, r in enumerate(d["rounds"])]
    c = d["commits"]
    return ["### Cached click against the layout before the Viewport", "",
            f"`bench/bench_studio.py` run alternately in a checkout of `{c['before']}` and of `{c['this']}` on one "
            f"machine ({_load_text(d['machine'])}): the median over rounds is **{d['ratio_cached_p50']:.2f}×** "
            f"(goal ≤ {d['goal']:g}×: {'met' if d['met'] else 'not met'}).", "", *rows, "",
            f"`{d['command']}`."]


def first_click() -> list[str]:
    d = _load("bench_first_click")
    if not d or not d.get("runs"):
        return []
    r = d["runs"][0]
    cached = statistics.median(c["ms"] for c in r["cached_clicks"])
    return ["### First click", "",
            f"In real Chromium ({d['machine'].get('chromium', '?')}, {d['viewport'][0]}x{d['viewport'][1]}), from the "
            f"start of `python app.py` on a fresh workspace, the page opened when the URL prints "
            f"({_load_text(d['machine'])}):", "",
            "| step | time |", "|---|---|",
            f"| start → URL printed | {r['start_to_url_s']:.1f} s |",
            f"| URL → the page takes a click (cloud shown, warm start done) | {r['url_to_clickable_s']:.1f} s |",
            f"| first click → the masks of every model shown | {r['first_click']['ms']:,.0f} ms |",
            f"| a later click on the same frame (median of {len(r['cached_clicks'])}) | {cached:,.0f} ms |",
            f"| a corrective click on a panel | {r['corrective_click']['ms']:,.0f} ms |",
            f"| start → first masks | {r['start_to_first_masks_s']:.1f} s |", "",
            f"First click = **{r['first_click']['ms'] / cached:.2f}×** a cached one (goal ≤ 1.5×); a cached click "
            f"{cached / 1000:.2f} s (goal ≤ 0.5 s, the panels' images included). `{d['command']}`.",
            *_where_the_click_goes(r["cached_clicks"][-1])]


def _where_the_click_goes(c: dict) -> list[str]:
    """Where the browser spent the last cached click (the bench records it since its tracing was added)."""
    if "long_tasks_ms" not in c:
        return []
    tasks = ", ".join(f"{d:,.0f} ms at +{t:,.0f} ms" for t, d in c["long_tasks_ms"])
    last = max(c["arrivals_ms"].values()) if c["arrivals_ms"] else None
    return ["", f"Where the last cached click's {c['ms']:,.0f} ms went in the page: main-thread tasks over 50 ms "
                f"{tasks or 'none'}; every new texture attached by +{last:,.0f} ms; {c['frames']} animation frames, "
                f"the longest gap {c['max_frame_gap_ms']:,.0f} ms."]


def section() -> list[str]:
    """The section's lines (empty when no bench has written its JSON yet)."""
    parts = click_path() + [""] + compare() + [""] + first_click()
    body = [p for p in parts]
    if not any(body):
        return []
    return ["## Studio interaction", "",
            "What a person at the studio waits for; each benchmark drives a real studio (a websocket client or "
            "Chromium) and records its machine.", "", *body]

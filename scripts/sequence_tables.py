"""The "Sequences" section of docs/results.md from bench/results/sequences/sequences.json (called by
scripts/readme_tables.py; reads files only, no torch)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parents[1]
PATH = ROOT / "bench" / "results" / "sequences" / "sequences.json"
READING = {"every-frame": "the click on every frame", "propagate": "click on frame 0 + propagation, a click at "
           "each flagged frame", "propagate-no-stop": "click on frame 0 + propagation, stop rule off"}


def section(stamp: Callable[[set[str]], list[str]], path: Path = PATH) -> list[str]:
    """Markdown lines: heading, what was measured, the weights stamp, the table, the command."""
    out = ["## Sequences", ""]
    if not path.is_file():
        return out + ["No sequence results yet: `python bench/bench_sequences.py`."]
    d: dict[str, Any] = json.loads(path.read_text())
    st = d["settings"]
    out += [f"Masks through {st['sequences']} sequences of {st['frames']} frames of the synthetic `sequence` "
            f"domain at {st['size']} (a camera orbiting a table scene; the {st['max_objects']} largest objects of "
            "frame 0 per sequence), sam-tiny zero-shot and the shipped adapters. J&F as DAVIS defines it "
            "(J = region IoU, F = boundary F1 at 2 px; per object over the frames, then over objects). Clicks and "
            "corrections are totals over all objects; time is the protocol's wall time over the click-on-every-"
            "frame protocol's in the same run (each protocol computes its own embeddings).", ""]
    out += stamp({d["base_identity"]} if d.get("base_identity") else set()) + [""]
    out += ["| model | protocol | J | F | J&F | clicks | corrections | time vs every frame |", "|---|---|---|---|---|---|---|---|"]
    for r in d["summary"]:
        out.append(f"| {r['model']} | {r['protocol']} ({READING.get(r['protocol'], '')}) | {r['J']:.3f} | "
                   f"{r['F']:.3f} | {r['J&F']:.3f} | {r['clicks']} | {r['corrections']} | "
                   f"{r['time_vs_every_frame']:.2f} |")
    m = d.get("machine", {})
    out += ["", f"`{d['command']}` on {m.get('cpu', 'an unrecorded CPU')} ({m.get('cpus', '?')} CPUs, load "
            f"average {m.get('load_avg', ['?'])[0]} at the end: a shared machine)."]
    return out

"""Benchmark: masks through a sequence. One click on frame 0 + propagation vs the same click on every frame.

For each model (sam-tiny zero-shot and the shipped adapters) and each sequence of the synthetic `sequence`
domain (rendered here, deterministic), three protocols (backend/sequences/protocol.py): `every-frame` (the click
on every frame), `propagate` (the click on frame 0, propagation with the stop rule, one corrective click at
each flagged frame, resumed), `propagate-no-stop` (the stop rule off, no corrections). J&F per the DAVIS
definition (J = IoU, F = boundary F1 at 2 px; per object over frames, then over objects), the clicks and the
corrections the stop rule asked for, and the wall time of each protocol relative to `every-frame` in the
same run.

Usage: .venv/bin/python bench/bench_sequences.py [--sequences 2] [--frames 8] [--size 320x240]
       [--models zero-shot,LoRA,RepSAM] [--max-objects 5] [--mode auto|memory|flow] [--out sequences.json]

A model is `zero-shot` (sam-tiny), a shipped adapter's name, or anything `load_model` takes (`random:sam2-toy`, a
SAM 2 `.pt`). Propagation follows `--mode` as the studio's does (backend/sequences/memory.py): `auto` runs SAM 2
models with SAM 2's own memory and every other model with the optical-flow propagator; `memory` / `flow` force one.
The clicks, the stop rule, the corrections and J&F are the same code either way; each cell and summary row names the
propagator it used (`mode`).
Resumable: each (model, sequence) cell is written to bench/results/sequences/cells/ as it finishes and skipped
when present with the same settings and base weights; bench/results/sequences/sequences.json gathers them.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from backend.atomic import atomic_write_json  # noqa: E402
from backend.data import open_dataset  # noqa: E402
from backend.data.synthetic.domains import domain_config  # noqa: E402
from backend.data.synthetic.generate import generate  # noqa: E402
from backend.models.cache import EmbeddingCache  # noqa: E402
from backend.models.catalog import shipped_adapter_dirs  # noqa: E402
from backend.models.identity import base_identity  # noqa: E402
from backend.models.loading import load_model  # noqa: E402
from backend.models.predictor import SamPredictor  # noqa: E402
from backend.models.sam2_video import memory_model  # noqa: E402
from backend.sequences import PropagationConfig, dataset_sequences  # noqa: E402
from backend.sequences.memory import PROPAGATION_MODES, Sam2MemoryPropagator, propagation_mode  # noqa: E402
from backend.sequences.protocol import PROTOCOLS, ground_truth, run_protocol  # noqa: E402
from bench._common import RESULTS, machine_info, table  # noqa: E402

OUT = RESULTS / "sequences"
SEED = 4040


def model_source(name: str) -> str:
    """What load_model takes for a bench model name: `zero-shot` = sam-tiny, a shipped adapter's folder, else the
    name itself (a registry name, `random:<name>`, a checkpoint path)."""
    if name == "zero-shot":
        return "sam-tiny"
    shipped = shipped_adapter_dirs()
    return str(shipped[name]) if name in shipped else name


def _cell_name(model: str, sequence: str, mode: str) -> str:
    safe = "".join(c if c.isalnum() or c in "-_.+" else "_" for c in model)
    return f"{safe}__{sequence}" + ("__memory" if mode == "memory" else "") + ".json"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequences", type=int, default=2)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--size", default="320x240")
    ap.add_argument("--models", default="zero-shot,LoRA,RepSAM")
    ap.add_argument("--max-objects", type=int, default=5, help="largest objects of frame 0 per sequence")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--mode", default="auto", choices=PROPAGATION_MODES, help="propagator (see the docstring)")
    ap.add_argument("--out", default="sequences.json", help="summary file under bench/results/sequences/")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    w, h = (int(v) for v in a.size.split("x"))
    settings = {"sequences": a.sequences, "frames": a.frames, "size": a.size, "max_objects": a.max_objects,
                "seed": SEED, "config": PropagationConfig().to_dict()}
    data = ROOT / "datasets" / "synth" / f"bench-sequences-{a.sequences}x{a.frames}-{a.size}"  # ignored by git
    if not (data / "metadata.json").is_file():
        generate("sequence", a.sequences * a.frames, data, seed=SEED, width=w, height=h, splits=(1.0, 0.0, 0.0),
                 config=domain_config("sequence", frames_per_scene=a.frames), overwrite=True)
    ds = open_dataset(data)
    seqs = dataset_sequences(ds)
    ident = base_identity("sam-tiny", "embedded")  # a cell of other weights is redone, never reused
    cells = OUT / "cells"
    cells.mkdir(parents=True, exist_ok=True)
    rows = []
    for model in a.models.split(","):
        handle = load_model(model_source(model))
        mode = propagation_mode(handle, a.mode, adapter=handle.active_adapter)
        own = model_source(model) != "sam-tiny" and model not in shipped_adapter_dirs()
        mident = handle.model_id if own else ident  # not sam-tiny's weights: the loaded model's own id
        pred, memory = None, None
        for name, idx in seqs.items():
            path = cells / _cell_name(model, name, mode)
            if path.is_file():
                import json
                cell = json.loads(path.read_text())
                if cell.get("settings") == settings and cell.get("base_identity") == mident:
                    rows.append(cell)
                    continue
            if pred is None:
                pred = SamPredictor(handle, cache=EmbeddingCache(64))
                memory = Sam2MemoryPropagator(memory_model(handle)) if mode == "memory" else None
            frames = [ds[i] for i in idx]
            gt = ground_truth(frames)
            gt = dict(sorted(gt.items(), key=lambda kv: -int(kv[1][0].sum()))[: a.max_objects])
            res = {}
            for proto in PROTOCOLS:
                pred.cache.clear()  # each protocol pays for its own embeddings (the timing ratio)
                t0 = time.perf_counter()
                r = run_protocol(pred, frames, gt, proto, memory=memory)
                r["wall_s"] = time.perf_counter() - t0
                res[proto] = r
            cell = {"model": model, "sequence": name, "settings": settings, "base_identity": mident, "protocols": res}
            if mode == "memory":
                cell["mode"] = mode
            atomic_write_json(path, cell)
            rows.append(cell)
            print(f"{model} {name}: " + ", ".join(f"{p} J&F {r['jf']:.3f}" for p, r in res.items()), flush=True)
    summary = []
    for model in a.models.split(","):
        mine = [c for c in rows if c["model"] == model]
        for proto in PROTOCOLS:
            rs = [c["protocols"][proto] for c in mine]
            base = sum(c["protocols"]["every-frame"]["wall_s"] for c in mine)
            summary.append({"model": model, "mode": mine[0].get("mode", "flow") if mine else a.mode,
                            "protocol": proto, "sequences": len(rs),
                            "objects": int(sum(r["objects"] for r in rs)),
                            "J": float(np.mean([r["j"] for r in rs])), "F": float(np.mean([r["f"] for r in rs])),
                            "J&F": float(np.mean([r["jf"] for r in rs])),
                            "clicks": int(sum(r["clicks"] for r in rs)),
                            "corrections": int(sum(r["corrections"] for r in rs)),
                            "time_vs_every_frame": float(sum(r["wall_s"] for r in rs) / base)})
    cols = ["model", "mode", "protocol", "sequences", "objects", "J", "F", "J&F", "clicks", "corrections",
            "time_vs_every_frame"]
    print(table(summary, cols))
    out = {"benchmark": "bench_sequences", "command": " ".join(["python", "bench/bench_sequences.py", *(argv or sys.argv[1:])]),
           "machine": machine_info(), "base_identity": ident, "settings": settings, "frames_per_sequence": a.frames,
           "note": "synthetic `sequence` domain (a camera orbiting a table scene), rendered by this script; sam-tiny "
                   "with the shipped weights; adapters = the shipped ones (trained on other domains' data)",
           "summary": summary, "cells": rows}
    atomic_write_json(OUT / a.out, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Benchmark: how far each encoder adapter moves the encoder's weights in the study's budget.

    bash scripts/render_study.sh        # once: the study's domains into datasets/study/
    .venv/bin/python bench/bench_adapter_motion.py [--domain textureless] [--seed 42] [--rows "LoRA r 8,adalora"]
    # table + bench/results/bench_adapter_motion.json

The study (bench/results/experiments/study) found AdaLoRA scoring like the positive control `decoder-only` on every
domain. This measures why, rather than guessing: each row's cell is retrained exactly as the study trained it (its
`FinetuneConfig` rebuilt from the committed suite and learning rates, checked against the cell's recorded config),
and for every adapted linear layer of the image encoder (`attn.qkv`, `attn.proj`) the effective weight change
ΔW = layer(I) − base_layer(I) is read by probing with the identity matrix (exact for LoRA, DoRA, AdaLoRA and VeRA,
whose adapted layers are linear in their input), reported as ||ΔW||_F / ||W||_F: mean and max over layers, and the
sum of ||ΔW||_F over the encoder relative to LoRA r 8's. The cells' point mIoU come from the committed study.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import fields
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

from bench._common import cpu_name, machine_info, table, write_result  # noqa: E402
from backend.training.run import load_run  # noqa: E402
from backend.study.plans import suite_plans  # noqa: E402
from backend.study.suite import SuiteConfig, cell_config, cell_key, suite_lrs, suite_rows  # noqa: E402
from backend.training.trainer import finetune  # noqa: E402

STUDY = ROOT / "bench" / "results" / "experiments" / "study"
ROWS = "LoRA r 8,dora,adalora,vera"


def study_suite(header: dict) -> SuiteConfig:
    """The committed study's SuiteConfig, from its suite.json header (lists back to tuples)."""
    d = header["suite"]
    names = {f.name for f in fields(SuiteConfig)}
    return SuiteConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items() if k in names})


@torch.no_grad()
def weight_motion(model: torch.nn.Module) -> list[dict[str, float | str]]:
    """Per adapted encoder linear layer: name, ||ΔW||_F and ||W||_F (ΔW probed with the identity, bias cancels)."""
    out = []
    for name, m in model.named_modules():
        base = getattr(m, "base_layer", None)
        if not isinstance(base, torch.nn.Linear) or "vision_encoder" not in name:
            continue
        eye = torch.eye(base.in_features, dtype=base.weight.dtype, device=base.weight.device)
        delta = m(eye) - base(eye)  # (in, out) = ΔWᵀ
        out.append({"layer": name.split("vision_encoder.")[-1], "delta_fro": float(delta.norm()),
                    "weight_fro": float(base.weight.norm())})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--domain", default="textureless")
    ap.add_argument("--seed", type=int, default=42)
    ap.add_argument("--rows", default=ROWS, help=f"study rows, comma-separated (default {ROWS!r})")
    ap.add_argument("--data-root", default=str(ROOT / "datasets" / "study"))
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    header = json.loads((STUDY / "suite.json").read_text())
    suite = study_suite(header)
    data = Path(a.data_root) / a.domain
    if not data.exists():
        sys.exit(f"{data} does not exist: render the study's domains first (bash scripts/render_study.sh)")
    by_label = {v.label: v for v in suite_rows(suite)}
    wanted = [r.strip() for r in a.rows.split(",")]
    unknown = [r for r in wanted if r not in by_label]
    if unknown:
        sys.exit(f"unknown study rows {unknown}; the study's rows are {list(by_label)}")
    plans = suite_plans(suite, a.domain, out=STUDY, data_root=Path(a.data_root))  # the committed CKA cache
    rows, detail = [], {}
    with tempfile.TemporaryDirectory() as work:
        for label in wanted:
            v = by_label[label]
            cfg, safe = cell_config(suite, v, a.domain, str(data), a.seed, plans, Path(work), lrs=suite_lrs(STUDY))
            cell = json.loads((STUDY / "cells" / f"{safe}__{a.domain}__s{a.seed}.json").read_text())
            if cell.get("config") != cell_key(cfg):
                sys.exit(f"{label}: the rebuilt config differs from the study's cell; the study is out of date")
            t0 = time.time()
            res = finetune(cfg, evaluate_at_end=False)
            layers = weight_motion(load_run(res.run_dir).sam)
            rel = [x["delta_fro"] / x["weight_fro"] for x in layers]
            detail[label] = layers
            rows.append({"row": label, "method": v.method, "encoder params": cell["trainable"]["encoder"],
                         "lr": cfg.lr, "layers": len(layers), "mean |dW|/|W|": sum(rel) / len(rel),
                         "max |dW|/|W|": max(rel), "sum |dW|": sum(x["delta_fro"] for x in layers),
                         "point mIoU (study)": cell["eval"]["datasets"][a.domain]["point"]["miou"],
                         "train s": round(time.time() - t0, 1)})
            print(f"{label}: {rows[-1]['mean |dW|/|W|']:.2e} mean relative change, {rows[-1]['train s']} s",
                  flush=True)
    ref = next((r["sum |dW|"] for r in rows if r["method"] == "lora"), None)
    for r in rows:
        r["sum |dW| / LoRA's"] = r["sum |dW|"] / ref if ref else float("nan")
    control = json.loads((STUDY / "cells" / f"decoder-only__{a.domain}__s{a.seed}.json").read_text())
    control_miou = control["eval"]["datasets"][a.domain]["point"]["miou"]
    cols = ["row", "encoder params", "lr", "layers", "mean |dW|/|W|", "max |dW|/|W|", "sum |dW| / LoRA's",
            "point mIoU (study)", "train s"]
    print(f"\nencoder weight motion after the study's {suite.steps} steps, {a.domain}, seed {a.seed}, {cpu_name()} "
          f"(decoder-only's point mIoU: {control_miou:.4f})\n")
    print(table([{**r, "lr": f"{r['lr']:g}", "mean |dW|/|W|": f"{r['mean |dW|/|W|']:.2e}",
                  "max |dW|/|W|": f"{r['max |dW|/|W|']:.2e}"} for r in rows], cols))
    path = write_result("bench_adapter_motion", {
        "benchmark": "bench_adapter_motion", "machine": machine_info(threads=a.threads), "domain": a.domain,
        "seed": a.seed, "steps": suite.steps, "base": header["base"],
        "decoder_only_point_miou": control_miou, "rows": rows, "layers": detail})
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()

"""Annotation effort on the study's test splits: RITM clicks to 85 / 90 % IoU per domain and model, paired over objects.

    nice -n 5 python -m bench.bench_effort                 # run (resumes), then write the report
    python -m bench.bench_effort --report                  # only the report, from the records committed so far

Each domain's per-object records (click sequence, IoU after each click) go to bench/results/effort/<domain>/
instances.jsonl as each frame finishes, so a killed run resumes and partial results can be committed. The report
(bench/results/effort/summary.json, printed as a table) holds NoC@85, NoC@90, objects never reaching 90 % within
the click limit and mIoU after k clicks per domain and model, and each fine-tuned model against zero-shot on NoC@90
and NoC@85: a Wilcoxon signed-rank test over the objects both saw, Holm across the family (every model and domain
of one threshold). No decoder-only adapter ships with the repository, so the rows are what ships: LoRA, RepSAM-RGB
(RepSAM's ranks without depth) and RepSAM (with its depth head).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from backend.evaluation.config import EvaluationConfig
from backend.evaluation.effort import effort_summary, paired_clicks
from backend.evaluation.records import read_records
from bench._common import RESULTS, machine_info, table, write_result

ROOT = Path(__file__).resolve().parents[1]
OUT = RESULTS / "effort"
DOMAINS = ("textureless", "tabletop", "transparent")
ADAPTERS = ROOT / "backend" / "models" / "weights" / "adapters"
MODELS = {"zero-shot": "sam-tiny", "lora": "backend/models/weights/adapters/lora",
          "repsam-rgb": "backend/models/weights/adapters/repsam-rgb", "repsam": "backend/models/weights/adapters/repsam"}
REFERENCE = "zero-shot"
MAX_CLICKS = 20


def study_root(domains: tuple[str, ...] = DOMAINS) -> Path:
    """The study's rendered domains: the main checkout's when present, else this checkout's datasets/study."""
    for root in (ROOT / "datasets" / "study", ROOT.parent / "main" / "datasets" / "study"):
        if all((root / d / "metadata.json").exists() for d in domains):
            return root
    raise SystemExit("the study's domains are not rendered: run `bash scripts/render_study.sh` first")


def config(domain: str, root: Path) -> EvaluationConfig:
    """The evaluation of one domain's test split (paths relative to the repository, so records are portable)."""
    data = root / domain
    dataset = data.relative_to(ROOT).as_posix() if data.is_relative_to(ROOT) else str(data)
    return EvaluationConfig(models=tuple(MODELS.values()), labels=tuple(MODELS), dataset=dataset, split="test",
                            prompt="clicks", max_clicks=MAX_CLICKS, out=(OUT / domain).relative_to(ROOT).as_posix())


def holm_adjust(p: list[float]) -> list[float]:
    """Holm-Bonferroni adjusted p-values (step-down, monotone, capped at 1)."""
    order = np.argsort(p)
    adj = np.empty(len(p))
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (len(p) - rank) * p[i]))
        adj[i] = running
    return [float(v) for v in adj]


def test_frames(domains: tuple[str, ...] = DOMAINS) -> dict[str, int]:
    """Frames of each rendered domain's test split (0 where it is not rendered)."""
    from backend.data import open_dataset

    out = {}
    for d in domains:
        try:
            out[d] = len(open_dataset(study_root((d,)) / d, split="test"))
        except SystemExit:
            out[d] = 0
    return out


def weights() -> dict[str, Any]:
    """The base weights' identity and each shipped adapter's content hash (what the records were made on)."""
    from backend.models.identity import base_identity
    from backend.models.prefetch import weights_identity

    return {"base_identity": base_identity("sam-tiny", "embedded"),
            "adapters": {m: weights_identity(ROOT / p) for m, p in MODELS.items() if "/" in p}}


def report(domains: tuple[str, ...] = DOMAINS, *, alpha: float = 0.05, out: Path = OUT,
           totals: dict[str, int] | None = None, weights: dict[str, Any] | None = None) -> dict[str, Any]:
    """Aggregate whatever records exist under `out` into the summary (pure reading; no model is run).

    totals: test frames per domain, to say which domains are complete (unknown = not complete); weights: what
    `weights()` returns, recorded with the numbers."""
    per: dict[str, Any] = {}
    tests: list[dict[str, Any]] = []
    for d in domains:
        recs = [r for r in read_records(out / d / "instances.jsonl") if not r.get("empty")]
        if not recs:
            continue
        # only objects every model has finished, so the rows of a partial run compare the same objects
        keys = {m: {(r["frame_index"], r["instance_id"]) for r in recs if r["model"] == m} for m in MODELS}
        common = set.intersection(*keys.values()) if all(keys.values()) else set()
        recs = [r for r in recs if (r["frame_index"], r["instance_id"]) in common]
        s = effort_summary(recs, max_clicks=MAX_CLICKS)
        per[d] = {"frames": len({r["frame_index"] for r in recs}), "test_frames": (totals or {}).get(d),
                  "objects": len(common), **s}
        for m in MODELS:
            if m == REFERENCE:
                continue
            for t in (0.90, 0.85):
                tests.append({"domain": d, "model": m, **paired_clicks(recs, REFERENCE, m, threshold=t,
                                                                       max_clicks=MAX_CLICKS)})
    for t in (0.90, 0.85):
        fam = [x for x in tests if x["threshold"] == t]
        for x, a in zip(fam, holm_adjust([x["p"] for x in fam])):
            x["p_holm"], x["significant"] = a, bool(a < alpha)
    return {**(weights or {}), "max_clicks": MAX_CLICKS, "reference": REFERENCE, "models": MODELS,
            "alpha": alpha, "family": "Holm over every (model, domain) pair of one threshold",
            "domains": per, "tests": tests, "machine": machine_info(),
            "complete": {d: bool(d in per and (totals or {}).get(d) and per[d]["frames"] >= totals[d])
                         for d in domains}}


def print_report(res: dict[str, Any]) -> None:
    rows = []
    for d, s in res["domains"].items():
        for m, st in s["overall"].items():
            at = st["miou_at"]
            rows.append({"domain": d, "model": m, "objects": st["n"], "NoC@85": st["noc85"], "NoC@90": st["noc90"],
                         ">20 @90": st["fail90"], "mIoU@1": at[0], "mIoU@3": at[2], "mIoU@5": at[4], "mIoU@20": at[-1]})
    print(table(rows, ["domain", "model", "objects", "NoC@85", "NoC@90", ">20 @90", "mIoU@1", "mIoU@3", "mIoU@5",
                       "mIoU@20"]))
    print()
    trows = [{"domain": x["domain"], "model": x["model"], "IoU": f"{round(x['threshold'] * 100)} %", "n": x["n"],
              "clicks saved": x["saved"], "fewer/more": f"{x['fewer']}/{x['more']}", "p": x["p"],
              "p (Holm)": x["p_holm"], "sig.": "yes" if x["significant"] else "no"} for x in res["tests"]]
    print(table(trows, ["domain", "model", "IoU", "n", "clicks saved", "fewer/more", "p", "p (Holm)", "sig."]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--report", action="store_true", help="only aggregate the records written so far")
    ap.add_argument("--domain", action="append", choices=DOMAINS, help="run only these domains (repeatable)")
    ap.add_argument("--max-frames", type=int, default=None, help="at most this many test frames per domain")
    ap.add_argument("--step", type=int, default=4, help="frames of each domain per round")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (the machine is shared)")
    a = ap.parse_args(argv)
    domains = tuple(a.domain or DOMAINS)
    totals = test_frames(DOMAINS)
    w = weights()
    if not a.report:
        import torch

        from backend.evaluation.runner import evaluate_dataset

        torch.set_num_threads(a.threads)
        root = study_root(domains)
        # round robin, `--step` frames of each domain per round, so every domain has rows early and a stopped
        # run leaves each with its first frames done; the report is rewritten after every round
        upto = 0
        while upto < max(totals[d] for d in domains):
            upto += a.step
            if a.max_frames:
                upto = min(upto, a.max_frames)
            for d in domains:
                if upto - a.step < totals[d]:
                    evaluate_dataset(EvaluationConfig(**{**config(d, root).to_dict(), "max_frames": upto}))
                    print(f"{d}: frames up to {min(upto, totals[d])} of {totals[d]} done", file=sys.stderr, flush=True)
            write_result("effort/summary", report(DOMAINS, totals=totals, weights=w))
            if a.max_frames and upto >= a.max_frames:
                break
    res = report(DOMAINS, totals=totals, weights=w)
    path = write_result("effort/summary", res)
    print_report(res)
    print(f"wrote {path.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

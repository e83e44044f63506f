"""`--suite paper`: the paper's experimental design on the six real benchmarks, found under one data root.

    python -m backend.study --suite paper --data-root /data/bench --model sam-vit-h \
        --weights /ckpt/sam_vit_h_4b8939.pth --device cuda --executor ray --ray-address auto

Each sub-folder of the data root is recognised by its layout (`backend.data.formats.detect_format`): OCID,
ClearGrasp, GraspNet-1Billion, WISDOM, YCB-Video and LINEMOD (BOP). The design (paper, Implementation Details;
`paper/NOTES.md` for what it gets wrong) is: SAM ViT-H, AdamW lr 1e-4 / weight decay 0.01 (FinetuneConfig's
defaults), batch 8, bf16 autocast on CUDA, 50 epochs, 5 seeds (42, 123, 456, 789, 1024), CKA from 500 training
images per target, all nine rows (zero-shot, full, LoRA, DoRA, AdaLoRA, VeRA, SAM-Adapter, RepSAM, RepSAM-RGB) on
every benchmark plus the ablations on one (ClearGrasp when present: transparency is where depth matters most).

A suite has one step count for all its domains, so the paper's 50 epochs are turned into steps over the mean
training-split size of the benchmarks found (stated in the suite name's record, suite.json); per-domain epochs
would need a field of `SuiteConfig`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from backend.errors import ConfigError, DatasetError

__all__ = ["PAPER_FORMATS", "PAPER_EPOCHS", "PAPER_BATCH", "PAPER_SEEDS", "find_benchmarks", "paper_design"]

PAPER_FORMATS = {"ocid": "OCID", "cleargrasp": "ClearGrasp", "graspnet": "GraspNet-1Billion", "wisdom": "WISDOM",
                 "ycbv": "YCB-Video", "bop": "LINEMOD (BOP)"}
PAPER_EPOCHS = 50
PAPER_BATCH = 8
PAPER_CKA_IMAGES = 500
PAPER_SEEDS = (42, 123, 456, 789, 1024)
ABLATION_PREFERENCE = ("cleargrasp", "ocid", "graspnet", "wisdom", "ycbv", "bop")


def find_benchmarks(data_root: Path) -> dict[str, str]:
    """Format name -> folder name of every paper benchmark directly under `data_root` (detected by layout).

    Raises:
        DatasetError: the root is missing, or two folders hold the same benchmark.
    """
    from backend.data.formats import detect_format

    root = Path(data_root)
    if not root.is_dir():
        raise DatasetError(f"--data-root {root} is not a folder; it must hold one folder per benchmark "
                           f"({', '.join(PAPER_FORMATS.values())}), see datasets/README.md")
    found: dict[str, str] = {}
    for d in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        try:
            fmt = detect_format(d)
        except DatasetError:
            continue  # not a benchmark (e.g. the synthetic domains, a cache)
        if fmt not in PAPER_FORMATS:
            continue
        if fmt in found:
            raise DatasetError(f"{root} holds two {PAPER_FORMATS[fmt]} folders ({found[fmt]}, {d.name}); keep one")
        found[fmt] = d.name
    return found


def paper_design(data_root: Path | None, *, model: str | None = None, weights: str | None = None,
                 allow_missing: bool = False, epochs: int = PAPER_EPOCHS) -> dict[str, Any]:
    """The paper's suite on the benchmarks under `data_root`, as `SuiteConfig` keyword arguments.

    Args:
        data_root: folder with the six benchmark folders (any names: each is recognised by its layout).
        model: registry name (default sam-vit-h; sam-vit-b / sam-vit-l / sam-tiny for smaller runs).
        weights: Meta `.pth` or Hugging Face folder of that model ("random" only for tests); required.
        allow_missing: run on the benchmarks found instead of refusing when some of the six are absent.
        epochs: passes over the (mean) training split.

    Raises:
        ConfigError: no weights; DatasetError: no data root, or benchmarks missing without `allow_missing`.
    """
    from backend.data.formats import open_dataset

    if data_root is None:
        raise DatasetError("--suite paper needs --data-root: a folder with the six benchmark folders "
                           f"({', '.join(PAPER_FORMATS.values())})")
    if not weights:
        raise ConfigError("--suite paper needs --weights: a Meta SAM checkpoint (.pth) or a Hugging Face SAM folder "
                          "of --model (default sam-vit-h); nothing can be downloaded here")
    found = find_benchmarks(Path(data_root))
    missing = [PAPER_FORMATS[f] for f in PAPER_FORMATS if f not in found]
    if missing and not allow_missing:
        raise DatasetError(f"{data_root} lacks {', '.join(missing)} (found: "
                           f"{', '.join(PAPER_FORMATS[f] for f in found) or 'none'}); add them (see datasets/README.md) "
                           "or pass --allow-missing to run on the benchmarks found")
    if not found:
        raise DatasetError(f"{data_root} holds none of the paper's benchmarks ({', '.join(PAPER_FORMATS.values())})")
    domains = tuple(found[f] for f in PAPER_FORMATS if f in found)
    n_train = [len(open_dataset(Path(data_root) / found[f], split="train")) for f in PAPER_FORMATS if f in found]
    mean_train = sum(n_train) / len(n_train)
    steps = max(1, epochs * math.ceil(mean_train / PAPER_BATCH))
    ablation = next(found[f] for f in ABLATION_PREFERENCE if f in found)
    return {"name": "paper", "domains": domains, "ablation_domains": (ablation,), "seeds": PAPER_SEEDS,
            "steps": steps, "batch_images": PAPER_BATCH, "max_train_frames": None, "max_eval_frames": None,
            "weights": str(weights), "model": model or "sam-vit-h", "cka_images": PAPER_CKA_IMAGES}

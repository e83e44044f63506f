"""Shared by the bench/ scripts: machine description and result writing (JSON beside a printed table)."""

from __future__ import annotations

import os
import platform
import sys
from pathlib import Path
from typing import Any

from backend.atomic import atomic_write_json

RESULTS = Path(__file__).resolve().parent / "results"


def cpu_name() -> str:
    """The CPU's model name (/proc/cpuinfo), so timings from different machines are never compared blindly."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def machine_info(**extra: Any) -> dict[str, Any]:
    """Platform, CPU name, CPU count, Python and the 1/5/15-min load average (a loaded machine reads slower)."""
    info = {"platform": platform.platform(), "cpu": cpu_name(), "processor": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(), "python": platform.python_version(),
            "load_avg": [round(x, 2) for x in os.getloadavg()]}
    try:
        import torch

        info["torch"] = torch.__version__
        info["torch_threads"] = torch.get_num_threads()
    except ImportError:
        pass
    return {**info, **extra}


def write_result(name: str, result: dict[str, Any]) -> Path:
    """Write bench/results/<name>.json atomically, with the command that produced it."""
    result = {"command": " ".join([Path(sys.executable).name, *sys.argv]), **result}
    return atomic_write_json(RESULTS / f"{name}.json", result)


def table(rows: list[dict[str, Any]], columns: list[str]) -> str:
    """A markdown table of `rows` (floats with 3 decimals)."""
    fmt = lambda v: f"{v:.3f}" if isinstance(v, float) else str(v)  # noqa: E731
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(fmt(r.get(c, "")) for c in columns) + " |" for r in rows]
    return "\n".join(lines)

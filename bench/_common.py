"""Shared by the bench/ scripts: machine description and result writing (JSON beside a printed table)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from backend.atomic import atomic_write_json
from backend.machine import cpu_name, machine_info

__all__ = ["RESULTS", "cpu_name", "machine_info", "table", "write_result"]

RESULTS = Path(__file__).resolve().parent / "results"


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

"""The machine a measurement ran on: CPU name, core count, platform, load. Every timing the project writes (bench/
results, the dry-run estimates) carries it, so numbers from different machines are never compared blindly."""

from __future__ import annotations

import os
import platform
import socket
from pathlib import Path
from typing import Any

__all__ = ["cpu_name", "machine_info"]


def cpu_name() -> str:
    """The CPU's model name (/proc/cpuinfo `model name`; the platform's processor string where there is none)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def machine_info(**extra: Any) -> dict[str, Any]:
    """Host, platform, CPU name, CPU count, Python, the 1/5/15-min load average (a loaded machine reads slower) and,
    when torch is installed, its version and thread count; `extra` keys are added (or override)."""
    info: dict[str, Any] = {"host": socket.gethostname(), "platform": platform.platform(), "cpu": cpu_name(),
                            "processor": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
                            "python": platform.python_version(),
                            "load_avg": [round(x, 2) for x in os.getloadavg()]}
    try:
        import torch

        info["torch"] = torch.__version__
        info["torch_threads"] = torch.get_num_threads()
    except ImportError:
        pass
    return {**info, **extra}

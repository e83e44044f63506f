"""The catalogue of models a studio can compare: configured bases (zero-shot), the adapters shipped with the repo,
and finished fine-tune runs of the workspace."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from backend.errors import ConfigError, RepSAMError
from backend.models.run_folder import RunPaths, finished_runs, read_run_model

__all__ = ["ModelEntry", "model_catalog", "shipped_adapter_dirs", "stale_note", "run_dirs"]

_RETRAIN = "retrain with `python scripts/train_shipped_adapters.py`"


@dataclass(frozen=True)
class ModelEntry:
    """A model the studio can compare.

    Args:
        name: id passed to `Engine.segment` (`sam-tiny`, `sam-tiny+lora`, `run:<folder>`, or a checkpoint path).
        label: what the UI shows (random-init models say so).
        kind: `zero-shot` | `lora` | `repsam` | `repsam-rgb` | `run` | `real` | `random`.
        pretrained: False for random-init bases.
        description: one line.
        base: the base model it runs on (registry name, `random:<name>` or a path).
        run_dir: the run folder of an adapter (shipped or trained), None for a plain base.
    """

    name: str
    label: str
    kind: str
    pretrained: bool
    description: str
    base: str
    run_dir: Path | None = None


def shipped_adapter_dirs() -> dict[str, Path]:
    """Run folders of the adapters shipped with the repo for sam-tiny ({"LoRA": dir, "RepSAM": dir, "RepSAM-RGB": dir},
    those present)."""
    from backend.models.embedded import WEIGHTS_DIR  # torch: backend.api imports this module, torch-free at start-up

    out = {}
    for label, sub in (("LoRA", "lora"), ("RepSAM", "repsam"), ("RepSAM-RGB", "repsam-rgb")):
        d = WEIGHTS_DIR / "adapters" / sub
        if RunPaths(d).config.exists():
            out[label] = d
    return out


def stale_note(adapter_dir: Path) -> str:
    """Non-empty when a shipped adapter was trained on other sam-tiny weights than the ones shipped now.

    Compares the sha256 identity of the base weights recorded in SUMMARY.json ("base") with the shipped file's.
    """
    summary_path = adapter_dir.parent / "SUMMARY.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    if not summary.get("base"):
        return f"{summary_path} does not record the base weights the adapter was trained on: {_RETRAIN}"
    from backend.models.identity import base_identity  # torch: see shipped_adapter_dirs

    try:
        now_id = base_identity("sam-tiny", "embedded")
    except ConfigError:  # no shipped weights at all: nothing to compare against
        return ""
    if summary["base"] == now_id:
        return ""
    return f"trained on sam-tiny weights {summary['base']}, but the shipped weights are {now_id}: {_RETRAIN}"


def run_dirs(workspace: Path) -> list[Path]:
    """Finished run folders of the workspace (`backend.models.run_folder.finished_runs`)."""
    return finished_runs(workspace)


def model_catalog(models: tuple[str, ...], workspace: Path) -> list[ModelEntry]:
    """Every model the studio can compare: configured bases (zero-shot), shipped adapters, finished runs."""
    from backend.models.loading import list_models as _registry_models  # torch: see shipped_adapter_dirs

    entries: list[ModelEntry] = []
    known = {m["name"]: m for m in _registry_models()}
    for name in models:
        m = known.get(name)
        if name.startswith("random:"):
            entries.append(ModelEntry(name=name, label=f"{name.removeprefix('random:')} [random init, not pretrained]",
                                      kind="random", pretrained=False, description="random-init model (tests)",
                                      base=name))
        elif m is not None:
            kind = "random" if m.get("kind") == "random" or not m.get("available", True) else "zero-shot"
            entries.append(ModelEntry(name=name, label=f"{name} (zero-shot)" if kind != "random" else
                                      f"{name} [random init, not pretrained]", kind=kind,
                                      pretrained=kind != "random", description=m.get("description", ""),
                                      base=name))
        else:
            entries.append(ModelEntry(name=str(name), label=f"{Path(name).name} (zero-shot)", kind="real",
                                      pretrained=True, description=f"checkpoint {name}", base=str(name)))
    if "sam-tiny" in models:
        for label, d in shipped_adapter_dirs().items():
            note = stale_note(d)
            entries.append(ModelEntry(name=f"sam-tiny+{label.lower()}",
                                      label=f"sam-tiny + {label} (shipped{', stale' if note else ''})",
                                      kind=label.lower(), pretrained=True,
                                      description=note or f"{label} adapter trained on the synthetic robotic "
                                      "domains by scripts/train_shipped_adapters.py", base="sam-tiny", run_dir=d))
    for d in run_dirs(workspace):
        try:
            run = read_run_model(d)
        except RepSAMError:
            continue
        entries.append(ModelEntry(name=f"run:{d.name}", label=f"{d.name} ({run.adapter.method})", kind="run",
                                  pretrained=run.weights != "random", description=f"fine-tune run {d}",
                                  base=run.base, run_dir=d))
    return entries


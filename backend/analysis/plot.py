"""Text and image views of layer-similarity reports: a per-layer table, an ASCII plot, and a PNG (matplotlib).

Every view names the measure it shows and its definition.
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from pathlib import Path

from backend.analysis.allocation import RankPlan
from backend.analysis.report import LayerSimilarityReport
from backend.atomic import atomic_path
from backend.errors import ConfigError

__all__ = ["format_table", "ascii_plot", "save_png", "png_available"]

_MARKS = "*o+x#@%&"


def _check(reports: Sequence[LayerSimilarityReport]) -> None:
    if not reports:
        raise ConfigError("nothing to show: pass at least one LayerSimilarityReport")
    if len({r.measure for r in reports}) > 1 or len({len(r.layers) for r in reports}) > 1:
        raise ConfigError("reports shown together must share one measure and one depth")


def _name(r: LayerSimilarityReport) -> str:
    return Path(r.target).name or r.target


def format_table(reports: Sequence[LayerSimilarityReport], *, plan: RankPlan | None = None) -> str:
    """A per-layer table: value ± std per report (column = target), mean-shift term, and ranks of `plan`."""
    _check(reports)
    head = [f"measure: {reports[0].measure} — {reports[0].definition}",
            f"model {reports[0].model}, source {reports[0].source}, seeds {list(reports[0].seeds)}, "
            f"{reports[0].n_images} images per seed (source + target)"]
    cols = ["layer"] + [f"{_name(r)[:18]:>18}" for r in reports]
    has_shift = reports[0].measure == "domain"
    if has_shift:
        cols += [f"{('shift ' + _name(r))[:14]:>14}" for r in reports]
    if plan is not None:
        cols.append("rank")
    lines = head + ["  ".join(cols)]
    for i in range(len(reports[0].layers)):
        row = [f"{i:>5}"] + [f"{r.layers[i].value:>9.4f} ± {r.layers[i].std:<6.4f}" for r in reports]
        if has_shift:
            row += [f"{r.layers[i].mean_shift if r.layers[i].mean_shift is not None else float('nan'):>14.4f}"
                    for r in reports]
        if plan is not None:
            row.append(f"{plan.ranks[i]:>4}")
        lines.append("  ".join(row))
    if plan is not None:
        lines.append(f"plan {plan.strategy}: {plan.method}; {plan.trainable_params:,} trainable LoRA parameters "
                     f"(budget {plan.budget:,})")
    for r in reports:
        lines += [f"note: {n}" for n in r.notes]
    return "\n".join(lines)


def ascii_plot(reports: Sequence[LayerSimilarityReport], *, width: int = 50, lo: float = 0.0,
               hi: float = 1.0) -> str:
    """One row per layer, one mark per report at its value on a [lo, hi] axis `width` characters wide."""
    _check(reports)
    if width < 10 or not hi > lo:
        raise ConfigError(f"ascii_plot needs width >= 10 and hi > lo, got {width}, {lo}, {hi}")
    legend = "  ".join(f"{_MARKS[j % len(_MARKS)]} {_name(r)}" for j, r in enumerate(reports))
    lines = [f"{reports[0].measure} similarity per layer ({lo:g} .. {hi:g}); {legend}"]
    for i in range(len(reports[0].layers)):
        row = [" "] * (width + 1)
        for j, r in enumerate(reports):
            v = r.layers[i].value
            if v == v:  # not nan
                pos = int(round((min(max(v, lo), hi) - lo) / (hi - lo) * width))
                row[pos] = _MARKS[j % len(_MARKS)]
        lines.append(f"{i:>3} |{''.join(row)}|")
    lines.append("    " + f"{lo:<{width // 2}g}" + f"{hi:>{width - width // 2 + 1}g}")
    return "\n".join(lines)


def png_available() -> bool:
    """True when matplotlib can be imported (PNG output needs it)."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def save_png(reports: Sequence[LayerSimilarityReport], path: str | Path, *, plan: RankPlan | None = None) -> Path | None:
    """Plot value ± std per layer for each report (and the plan's ranks) to a PNG, atomically.

    Returns the path, or None when matplotlib is not installed (the caller should say so).
    """
    _check(reports)
    if not png_available():
        return None
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(8, 4.8), dpi=110)
    layers = list(range(len(reports[0].layers)))
    for r in reports:
        ax.errorbar(layers, r.values, yerr=r.stds, marker="o", ms=3, capsize=2, label=_name(r))
    ax.set_xlabel("encoder block (0-based)")
    ax.set_ylabel(f"{reports[0].measure} CKA")
    ax.set_xticks(layers)
    ax.grid(alpha=0.3)
    if plan is not None:
        ax2 = ax.twinx()
        ax2.bar(layers, [plan.ranks[i] for i in layers], alpha=0.15, color="k", label=f"rank ({plan.strategy})")
        ax2.set_ylabel(f"LoRA rank ({plan.strategy})")
    model = reports[0].model + (" (random init)" if reports[0].is_random else "")
    ax.set_title(f"{reports[0].measure} similarity per block — {model}, source {_name_src(reports[0])}", fontsize=9)
    ax.legend(fontsize=7, loc="best")
    fig.text(0.01, 0.01, "\n".join(textwrap.wrap(reports[0].definition, 140)), fontsize=5.5, va="bottom")
    fig.subplots_adjust(bottom=0.22)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png")
    finally:
        plt.close(fig)
    return path


def _name_src(r: LayerSimilarityReport) -> str:
    return Path(r.source).name or r.source

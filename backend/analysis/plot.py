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

__all__ = ["format_table", "ascii_plot", "save_png", "png_available", "stage_groups"]

_MARKS = "*o+x#@%&"


def _check(reports: Sequence[LayerSimilarityReport]) -> None:
    if not reports:
        raise ConfigError("nothing to show: pass at least one LayerSimilarityReport")
    if len({r.measure for r in reports}) > 1 or len({len(r.layers) for r in reports}) > 1:
        raise ConfigError("reports shown together must share one measure and one depth")


def _name(r: LayerSimilarityReport) -> str:
    return r.target_name


def stage_groups(r: LayerSimilarityReport) -> list[tuple[int, int, str]]:
    """(first block, last block, label) per encoder stage of a report whose blocks change shape (SAM 2's Hiera:
    `config["block_stages"]`); [] for a plain ViT (one stage) or a report without the record."""
    stages, widths, grids = (r.config.get(k) for k in ("block_stages", "block_widths", "block_grids"))
    if not stages or len(set(stages)) < 2 or len(stages) != len(r.layers):
        return []
    out, start = [], 0
    for i in range(1, len(stages) + 1):
        if i == len(stages) or stages[i] != stages[start]:
            label = f"stage {stages[start] + 1}: width {widths[start]}, {grids[start]}x{grids[start]} tokens" \
                if widths and grids else f"stage {stages[start] + 1}"
            out.append((start, i - 1, label))
            start = i
    return out


def format_table(reports: Sequence[LayerSimilarityReport], *, plan: RankPlan | None = None) -> str:
    """A per-layer table: value ± std per report (column = target), its same-domain floor and whether the block
    is shifted beyond it (`*`), the mean-shift term, and the ranks of `plan`."""
    _check(reports)
    first = reports[0]
    head = [f"measure: {first.measure} — {first.definition}",
            f"model {first.model}, source {first.source}, seeds {list(first.seeds)}, "
            f"{first.n_images} images per seed (source + target), tokens: {first.tokens}"]
    cols = ["layer"] + [f"{_name(r)[:18]:>18}" for r in reports]
    has_floor = all(r.has_floor for r in reports)
    has_shift = first.measure == "domain"
    if has_floor:
        cols += [f"{('floor ' + _name(r))[:17]:>17}" for r in reports]
    if has_shift:
        cols += [f"{('mshift ' + _name(r))[:14]:>14}" for r in reports]
    if plan is not None:
        cols.append("rank")
    lines = head + ["  ".join(cols)]
    for i in range(len(first.layers)):
        row = [f"{i:>5}"] + [f"{r.layers[i].value:>9.4f} ± {r.layers[i].std:<6.4f}" for r in reports]
        if has_floor:
            row += [f"{r.layers[i].floor:>8.4f} ± {r.layers[i].floor_std:<6.4f}{'*' if r.layers[i].shifted else ' '}"
                    for r in reports]
        if has_shift:
            row += [f"{r.layers[i].mean_shift if r.layers[i].mean_shift is not None else float('nan'):>14.4f}"
                    for r in reports]
        if plan is not None:
            row.append(f"{plan.ranks[i]:>4}")
        lines.append("  ".join(row))
    if has_floor:
        lines.append(f"floor: {first.floor_test}; * = shifted beyond the floor")
        for r in reports:
            shifted = r.shifted_layers()
            lines.append(f"{_name(r)}: " + (f"blocks {shifted} shifted beyond the floor" if shifted else
                                            "no measurable shift above the floor"))
    elif has_shift:
        lines.append("no same-domain floor in these reports: a low value may be sampling noise, not a shift")
    if plan is not None:
        lines.append(f"plan {plan.strategy}: {plan.method}; {plan.trainable_params:,} trainable LoRA parameters "
                     f"(budget {plan.budget:,})")
    for r in reports:
        lines += [f"note: {n}" for n in r.notes] + [f"WARNING: {w}" for w in r.warnings]
    return "\n".join(lines)


def ascii_plot(reports: Sequence[LayerSimilarityReport], *, width: int = 50, lo: float = 0.0,
               hi: float = 1.0) -> str:
    """One row per layer, one mark per report at its value on a [lo, hi] axis `width` characters wide."""
    _check(reports)
    if width < 10 or not hi > lo:
        raise ConfigError(f"ascii_plot needs width >= 10 and hi > lo, got {width}, {lo}, {hi}")
    legend = "  ".join(f"{_MARKS[j % len(_MARKS)]} {_name(r)}" for j, r in enumerate(reports))
    lines = [f"{reports[0].measure} similarity per layer ({lo:g} .. {hi:g}); {legend}"]
    starts = {first: label for first, _, label in stage_groups(reports[0])}
    for i in range(len(reports[0].layers)):
        if i in starts:
            lines.append(f"    -- {starts[i]}")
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
    if plan is not None:  # ranks behind the curves, as bars on whole-rank ticks
        ax2 = ax.twinx()
        ranks = [plan.ranks[i] for i in layers]
        ax2.bar(layers, ranks, alpha=0.15, color="k", width=0.8)
        ax2.set_ylabel(f"LoRA rank ({plan.strategy})")
        ax2.set_yticks(sorted(set(ranks)))
        ax2.set_ylim(0, max(ranks) * 1.15)
        ax.set_zorder(ax2.get_zorder() + 1)
        ax.patch.set_visible(False)
    drawn: list[list[float]] = []  # targets measured against one source share their floor: draw it once
    ringed = False
    for j, r in enumerate(reports):
        line = ax.errorbar(layers, r.values, yerr=r.stds, marker="o", ms=3, capsize=2, label=_name(r), zorder=3)
        colour = line[0].get_color()
        if r.has_floor:
            floor = [ls.floor for ls in r.layers]
            if not any(all(abs(a - b) < 1e-9 for a, b in zip(floor, f)) for f in drawn):
                lo = [ls.floor - ls.floor_std for ls in r.layers]
                hi = [ls.floor + ls.floor_std for ls in r.layers]
                ax.fill_between(layers, lo, hi, color="0.5" if len(reports) > 1 else colour, alpha=0.18, lw=0,
                                label="same-domain floor ± std" if not drawn else None, zorder=1)
                drawn.append(floor)
            shifted = r.shifted_layers()
            ax.scatter(shifted, [r.layers[i].value for i in shifted], s=60, facecolors="none", edgecolors=colour,
                       linewidths=1.5, zorder=4, label="shifted beyond the floor" if shifted and not ringed else None)
            ringed = ringed or bool(shifted)
    groups = stage_groups(reports[0])
    for k, (first, last, label) in enumerate(groups):  # Hiera: blocks grouped by stage (width, token grid)
        if k:
            ax.axvline(first - 0.5, color="0.4", lw=0.8, ls="--", zorder=0)
        ax.text((first + last) / 2, 1.0, label.replace(": ", "\n"), transform=ax.get_xaxis_transform(), ha="center",
                va="bottom", fontsize=6)
    ax.legend(fontsize=7, loc="lower left", ncol=2)
    ax.set_xlabel("encoder block (0-based)" + (", grouped by stage" if groups else ""))
    ax.set_ylabel(f"{reports[0].measure} CKA")
    ax.set_xticks(layers)
    ax.grid(alpha=0.3)
    model = reports[0].model + (" (random init)" if reports[0].is_random else "")
    ax.set_title(f"{reports[0].measure} similarity per block — {model}, source {_name_src(reports[0])}", fontsize=9, pad=20 if groups else 6)
    foot = reports[0].definition + ("" if not reports[0].has_floor else " | " + str(reports[0].floor_test))
    fig.text(0.01, 0.01, "\n".join(textwrap.wrap(foot, 140)), fontsize=5.5, va="bottom")
    fig.subplots_adjust(bottom=0.22)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png")
    finally:
        plt.close(fig)
    return path


def _name_src(r: LayerSimilarityReport) -> str:
    return Path(r.source).name or r.source

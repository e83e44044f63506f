"""CKA tab: the per-layer similarity between a source and a target domain (plotly), the regimes and the LoRA
rank plan it implies; computing a new report is a job (Jobs tab form, or the button here).
"""

from __future__ import annotations

import plotly.graph_objects as go

__all__ = ["CkaPanel", "cka_figure", "floor_summary", "report_title", "unique_titles", "regime_bands"]

# regime shading by rank: most adapted (highest rank) warm, least adapted cool
BAND_COLORS = ("rgba(240, 90, 60, 0.22)", "rgba(240, 180, 40, 0.20)", "rgba(60, 150, 240, 0.20)",
               "rgba(120, 200, 120, 0.18)")


def report_title(r) -> str:
    """A short label of a report: 'sam-tiny · natural → transparent (domain)'."""
    short = lambda s: str(s).rstrip("/").split("/")[-1]  # noqa: E731
    return f"{r.model} · {short(r.source)} → {r.target_name} ({r.measure})"


def unique_titles(reports: list) -> list[str]:
    """`report_title` of each report, numbered where several share one (newest first keeps the plain title)."""
    out, seen = [], {}
    for r in reports:
        t = report_title(r)
        seen[t] = seen.get(t, 0) + 1
        out.append(t if seen[t] == 1 else f"{t} #{seen[t]}")
    return out


def regime_bands(layers: list, ranks: dict) -> list[tuple[int, int, int]]:
    """Contiguous runs of equal rank as (first layer, last layer, rank), in layer order."""
    bands: list[tuple[int, int, int]] = []
    for layer in layers:
        r = ranks.get(layer, ranks.get(str(layer)))
        if r is None:
            continue
        if bands and bands[-1][2] == r:
            bands[-1] = (bands[-1][0], layer, r)
        else:
            bands.append((layer, layer, r))
    return bands


def cka_figure(report, plan=None) -> go.Figure:
    """Per-layer CKA (mean ± std) with the same-domain floor as a band, the blocks shifted beyond it ringed, the
    plan's regimes shaded and its ranks as bars on a second axis (ticks at the ranks the plan uses)."""
    layers = [ls.layer for ls in report.layers]
    vals = [ls.value for ls in report.layers]
    stds = [ls.std or 0.0 for ls in report.layers]
    fig = go.Figure()
    max_rank = 1
    ranks_used: list[int] = []
    if plan is not None:
        bands = regime_bands(layers, plan.ranks)
        order = sorted({r for _, _, r in bands}, reverse=True)
        for j, (a, b, r) in enumerate(bands):
            fig.add_vrect(x0=a - 0.5, x1=b + 0.5, fillcolor=BAND_COLORS[min(order.index(r), 3)], line_width=0,
                          layer="below")
            # one label per band at its centre; narrow neighbours alternate rows so labels never overlap
            fig.add_annotation(x=(a + b) / 2, y=1.0 if j % 2 == 0 or b - a >= 2 else 0.93, yref="paper",
                               text=f"r={r}", showarrow=False, font={"size": 10}, yanchor="bottom")
        rank_of = [plan.ranks.get(ly, plan.ranks.get(str(ly), 0)) for ly in layers]
        max_rank = max(rank_of + [1])
        ranks_used = sorted(set(rank_of))
        fig.add_trace(go.Bar(x=layers, y=rank_of, name="LoRA rank", yaxis="y2", width=0.45,
                             marker_color="rgba(200, 200, 200, 0.45)"))
    if report.has_floor:
        lo = [ls.floor - (ls.floor_std or 0.0) for ls in report.layers]
        hi = [ls.floor + (ls.floor_std or 0.0) for ls in report.layers]
        fig.add_trace(go.Scatter(x=layers + layers[::-1], y=hi + lo[::-1], fill="toself", mode="lines",
                                 line={"width": 0}, fillcolor="rgba(180, 180, 180, 0.25)", hoverinfo="skip",
                                 name="same-domain floor ± std"))
    fig.add_trace(go.Scatter(x=layers, y=vals, mode="lines+markers", name=report.measure,
                             error_y={"type": "data", "array": stds, "visible": True, "thickness": 1},
                             line={"color": "#4dabf7", "width": 2}, marker={"size": 6}))
    shifted = report.shifted_layers() if report.has_floor else []
    if shifted:
        fig.add_trace(go.Scatter(x=shifted, y=[vals[i] for i in shifted], mode="markers",
                                 name="shifted beyond the floor",
                                 marker={"size": 14, "symbol": "circle-open", "color": "#ff6b6b",
                                         "line": {"width": 2}}))
    lo_y = min([v - s for v, s in zip(vals, stds)] + ([ls.floor - (ls.floor_std or 0) for ls in report.layers]
                                                       if report.has_floor else []))
    fig.update_layout(
        margin={"l": 40, "r": 40, "t": 42, "b": 35}, height=300, template="plotly_dark",
        paper_bgcolor="rgba(0,0,0,0)", plot_bgcolor="rgba(0,0,0,0)",
        title={"text": report_title(report), "font": {"size": 12}, "y": 0.98},
        xaxis={"title": "encoder block", "dtick": 1 if len(layers) <= 16 else None},
        yaxis={"title": "similarity", "range": [max(0.0, min(0.5, lo_y - 0.05)), 1.02]},
        yaxis2={"title": "rank", "overlaying": "y", "side": "right", "showgrid": False,
                "range": [0, 2.2 * max_rank], "tickmode": "array", "tickvals": ranks_used,
                "ticktext": [str(r) for r in ranks_used]},  # whole ranks; bars stay in the lower half
        legend={"orientation": "h", "y": -0.25, "font": {"size": 10}},
    )
    return fig


def floor_summary(report) -> list[str]:
    """Markdown lines: which blocks are shifted beyond the floor (or that the report has none), and warnings."""
    if report.measure != "domain":
        lines = []
    elif not report.has_floor:
        lines = ["No same-domain floor in this report: low values may be sampling noise. Re-run the analysis."]
    elif any(ls.shifted is None for ls in report.layers):
        lines = ["The same-domain floor is drawn but could not be tested (one seed): re-run with 2 or more seeds "
                 "to tell a shift from sampling noise."]
    else:
        shifted = report.shifted_layers()
        lines = [f"Shifted beyond the floor: **blocks {', '.join(map(str, shifted))}**" if shifted else
                 "**No measurable shift above the floor**: the plan is uniform.",
                 f"<small>{report.floor_test}</small>"]
    return lines + [f"⚠ {w}" for w in report.warnings]


class CkaPanel:
    """Report picker, plot and plan of one tab."""

    def __init__(self, ui, tab) -> None:
        self.ui = ui
        self.client = ui.client
        self.engine = ui.engine
        self._reports: list = []
        gui = self.client.gui
        with tab:
            self.report = gui.add_dropdown("Report", options=["(no reports)"])
            self.strategy = gui.add_dropdown("Rank strategy", options=("regimes", "proportional", "uniform",
                                                                       "inverted", "random"))
            self.plot = gui.add_plotly(go.Figure(), aspect=1.4, visible=False)
            self.plan = gui.add_markdown("")
            self.refresh_btn = gui.add_button("Refresh reports")
            self.compute_btn = gui.add_button("Compute new (job)", hint="a CKA job for the chosen source/target")
            runs = [e.name for e in self.engine.list_models() if e.run_dir is not None] or ["(no fine-tuned model)"]
            self.moved_model = gui.add_dropdown("Fine-tuned model", options=runs)
            self.moved_btn = gui.add_button("Which blocks moved? (job)",
                                            hint="paired CKA of the model against its frozen base on its training images")
        self.report.on_update(lambda _: self.ui.background(self.draw, "draw CKA"))
        self.strategy.on_update(lambda _: self.ui.background(self.draw, "rank plan"))
        self.refresh_btn.on_click(lambda _: self.ui.background(self.refresh, "load CKA reports"))
        self.compute_btn.on_click(lambda _: self.ui.background(self._compute, "launch CKA"))
        self.moved_btn.on_click(lambda _: self.ui.background(self.launch_moved, "launch paired CKA"))
        self.ui.background(self.refresh, "load CKA reports")

    def refresh(self, *, select_newest: bool = False) -> None:
        """Re-read the engine's reports (newest first) and redraw; `select_newest` shows the newest one."""
        self._reports = list(self.engine.cka_reports())
        titles = unique_titles(self._reports) or ["(no reports)"]
        if select_newest and self.report.value != titles[0] and tuple(self.report.options) == tuple(titles):
            self.report.value = titles[0]
        elif tuple(self.report.options) != tuple(titles):
            keep = self.report.value if self.report.value in titles and not select_newest else titles[0]
            self.report.options = titles
            self.report.value = keep
        self.draw()

    def current(self):
        titles = unique_titles(self._reports)
        if self.report.value in titles:
            return self._reports[titles.index(self.report.value)]
        return None

    def draw(self) -> None:
        r = self.current()
        if r is None:
            self.plot.visible = False
            self.plan.content = "No CKA report yet: press **Compute new (job)** or launch one in the Jobs tab."
            return
        untested = r.has_floor and any(ls.shifted is None for ls in r.layers)
        # one seed cannot test the floor: plan from the raw similarity, and say so
        plan = self.engine.plan_ranks(r, strategy=self.strategy.value, respect_floor=not untested)
        self.plot.figure = cka_figure(r, plan)
        self.plot.visible = True
        lines = [f"**{report_title(r)}**  ", f"<small>{r.definition}</small>", *floor_summary(r)]
        if untested:
            lines.append("⚠ The floor was not tested (it needs 2 or more seeds, 5 recommended): the plan below "
                         "comes from the raw similarity, which may be sampling noise.")
        if plan is not None:
            bands = regime_bands([ls.layer for ls in r.layers], plan.ranks)
            lines.append(f"\nPlan **{plan.strategy}**: " + ", ".join(
                f"blocks {a}–{b} → r={k}" if a != b else f"block {a} → r={k}" for a, b, k in bands))
            lines.append(f"\ntrainable parameters: **{int(plan.trainable_params):,}**"
                         + (f" · {plan.method}" if plan.method else ""))
        self.plan.content = "\n".join(lines)
        self.ui.events.record(self.client.client_id, "cka_drawn", report=report_title(r),
                              layers=len(r.layers))

    def launch_moved(self) -> int:
        """Queue the paired CKA of the chosen fine-tuned model against its base on the Scene tab's dataset (the
        report shows up here)."""
        job_id = self.engine.submit_paired_cka(self.moved_model.value, images=self.ui.state.dataset)
        self.ui.jobs.queued(job_id, "cka")
        return job_id

    def _compute(self) -> None:
        r = self.current()
        if r is not None and r.measure == "domain":  # the same source / target again
            self.ui.jobs.launch_cka(str(r.source), str(r.target))
        else:
            self.ui.jobs.launch_cka(self.ui.jobs.cka_source.value, self.ui.jobs.cka_target.value)

"""Failures tab: where a model fails on a whole dataset, what the failures have in common, and which of them
another model fixed or broke.

A dataset evaluation is a job (`evaluate`); its instance records come back through the engine. The table lists
instances worst-first (filter by an attribute's bin); "Open in Compare" loads that frame with that prompt, so the
masks of every compared model appear in the viewport. Plots: IoU per attribute bin for each model, and IoU of
model A against model B on the same instances with the counts above and below the diagonal. "Send worst frames to
a session" puts the frames holding the worst instances on an annotation session's to-annotate list. An evaluation
run with the click protocol also shows its annotation effort (`effort_view`: NoC per model, mIoU vs clicks, the
costliest objects, replaying an object's clicks). A dataset or recording WITHOUT labels is ranked by the validated
label-free failure signal instead (`unlabelled_view`: "probably wrong, annotate first", sent to a session the same
way).
"""

from __future__ import annotations

from typing import Any

import plotly.graph_objects as go

from repsam_ui.effort_view import EffortView
from repsam_ui.unlabelled_view import UnlabelledView

__all__ = ["FailuresPanel", "attribute_figure", "scatter_figure", "worst_table", "ATTRIBUTES"]

ATTRIBUTES = ("area_px", "depth_valid", "mean_depth_m", "material", "family", "touches_border", "occlusion")
NONE = "(none)"
ANY = "(any)"
SHOWN = 15


def attribute_figure(summary: dict[str, Any], attribute: str, prompt: str) -> go.Figure:
    """Mean IoU per bin of `attribute`, one bar group per model (the bin's instance count in the hover)."""
    fig = go.Figure()
    bins = summary.get("bins", {}).get(attribute, [])
    for model, per in summary.get("by", {}).get(attribute, {}).items():
        cells = per.get(prompt, {})
        fig.add_trace(go.Bar(x=bins, y=[cells.get(b, {}).get("iou") for b in bins], name=model,
                             customdata=[cells.get(b, {}).get("n", 0) for b in bins],
                             hovertemplate="%{x}: IoU %{y:.3f} (n=%{customdata})<extra>" + model + "</extra>"))
    fig.update_layout(barmode="group", height=280, template="plotly_dark", paper_bgcolor="rgba(0,0,0,0)",
                      plot_bgcolor="rgba(0,0,0,0)", margin={"l": 40, "r": 10, "t": 30, "b": 40},
                      title={"text": f"{prompt} IoU by {attribute}", "font": {"size": 12}},
                      yaxis={"title": "mean IoU", "range": [0, 1]}, legend={"orientation": "h", "y": -0.3})
    return fig


def scatter_figure(fb: dict[str, Any], model_a: str, model_b: str) -> go.Figure:
    """IoU of `model_a` (x) against `model_b` (y) per instance, with the diagonal; above it `model_b` is better."""
    xs = [p[0] for p in fb["pairs"]]
    ys = [p[1] for p in fb["pairs"]]
    fig = go.Figure()
    fig.add_trace(go.Scatter(x=[0, 1], y=[0, 1], mode="lines", line={"color": "gray", "dash": "dot"},
                             name="equal", hoverinfo="skip"))
    fig.add_trace(go.Scatter(x=xs, y=ys, mode="markers", marker={"size": 6, "opacity": 0.7}, name="instances",
                             text=[f"frame {k[1]} instance {k[2]}" for *_, k in fb["pairs"]]))
    fig.update_layout(height=300, template="plotly_dark", paper_bgcolor="rgba(0,0,0,0)",
                      plot_bgcolor="rgba(0,0,0,0)", margin={"l": 45, "r": 10, "t": 30, "b": 40},
                      title={"text": f"{model_b} better: {fb['better']} · worse: {fb['worse']} · fixed "
                                     f"{fb['fixed']} · broken {fb['broken']}", "font": {"size": 11}},
                      xaxis={"title": f"IoU {model_a}", "range": [0, 1]},
                      yaxis={"title": f"IoU {model_b}", "range": [0, 1]}, showlegend=False)
    return fig


def worst_table(records: list[dict[str, Any]], *, limit: int = SHOWN) -> str:
    """A markdown table of the first `limit` records (already worst-first)."""
    lines = ["| # | frame | inst. | IoU | BF1 | area px | depth valid | material |", "|---|---|---|---|---|---|---|---|"]
    for i, r in enumerate(records[:limit]):
        lines.append(f"| {i} | {r['frame_id']} | {r['instance_id']} | {r['iou']:.3f} | {r['bf1']:.3f} | "
                     f"{r['area_px']} | {r['depth_valid']:.2f} | {r.get('material', '-')} |")
    return "\n".join(lines) if records else "No instance matches the filter."


class FailuresPanel:
    """Evaluation picker, worst-first table, breakdown plots and fixed / broken view of one tab."""

    def __init__(self, ui, tab) -> None:
        self.ui, self.client, self.engine = ui, ui.client, ui.engine
        self._records: list[dict[str, Any]] = []
        self._summary: dict[str, Any] = {}
        gui = self.client.gui
        with tab:
            self.evaluation = gui.add_dropdown("Evaluation", options=[NONE])
            self.refresh_btn = gui.add_button("Refresh evaluations")
            with gui.add_folder("New evaluation (job)", expand_by_default=False):
                self.new_dataset = gui.add_text("Dataset", initial_value="")
                self.new_split = gui.add_dropdown("Split", options=("test", "val", "train", "all"))
                self.new_max = gui.add_number("Max frames (0 = all)", initial_value=20, min=0, step=1)
                self.new_protocol = gui.add_dropdown("Prompts", options=("point and box", "clicks (NoC)"),
                                                     hint="clicks: the RITM protocol, up to 20 clicks per object")
                self.run_btn = gui.add_button("Evaluate the compared models")
            self.model = gui.add_dropdown("Model", options=[NONE])
            self.prompt = gui.add_dropdown("Prompt", options=("point", "box", "clicks"))
            self.attr = gui.add_dropdown("Filter by", options=(NONE, *ATTRIBUTES))
            self.bin = gui.add_dropdown("Value", options=[ANY])
            self.table = gui.add_markdown("Evaluate a dataset to see its failures.")
            self.pick = gui.add_dropdown("Instance", options=["-"])
            self.open_btn = gui.add_button("Open in Compare")
            self.plot_attr = gui.add_dropdown("Plot IoU by", options=ATTRIBUTES, initial_value="area_px")
            self.plot = gui.add_plotly(go.Figure(), aspect=1.6, visible=False)
            self.other = gui.add_dropdown("Fixed / broken vs", options=[NONE])
            self.scatter = gui.add_plotly(go.Figure(), aspect=1.2, visible=False)
            self.n_worst = gui.add_number("Worst frames", initial_value=10, min=1, step=1)
            self.send_btn = gui.add_button("Send worst frames to a session")
            self.status = gui.add_markdown("")
            self.effort = EffortView(self, gui)
            self.unlabelled = UnlabelledView(self, gui)
        bg = self.ui.background
        self.refresh_btn.on_click(lambda _: bg(self.refresh, "list evaluations"))
        self.evaluation.on_update(lambda _: bg(self.load, "load evaluation"))
        for h in (self.model, self.prompt, self.bin, self.plot_attr, self.other):
            h.on_update(lambda _: bg(self.draw, "failures view"))
        self.attr.on_update(lambda _: bg(self._attr_changed, "filter"))
        self.open_btn.on_click(lambda _: bg(self.open_selected, "open instance"))
        self.run_btn.on_click(lambda _: bg(self.launch, "launch evaluation"))
        self.send_btn.on_click(lambda _: bg(self.send_worst, "send to session"))
        bg(self.refresh, "list evaluations")

    # -- data ---------------------------------------------------------------------------------------------
    def refresh(self) -> None:
        names = [e.name for e in self.engine.evaluations()] or [NONE]
        if tuple(self.evaluation.options) != tuple(names):
            keep = self.evaluation.value if self.evaluation.value in names else names[0]
            self.evaluation.options = names
            self.evaluation.value = keep
        self.load()

    def load(self) -> None:
        name = self.evaluation.value
        if name == NONE:
            return
        self._summary = self.engine.evaluation_summary(name)
        self._records = self.engine.evaluation_records(name)
        models = list(dict.fromkeys(r["model"] for r in self._records)) or [NONE]
        for h, default in ((self.model, models[0]), (self.other, models[-1])):
            if tuple(h.options) != tuple(models):
                h.options = models
                h.value = default
        kinds = list(dict.fromkeys(r["prompt"] for r in self._records if "prompt" in r))
        if kinds and self.prompt.value not in kinds:
            self.prompt.value = kinds[0]
        self.draw()

    def _attr_changed(self) -> None:
        attr = self.attr.value
        options = [ANY] + (self._summary.get("bins", {}).get(attr, []) if attr != NONE else [])
        self.bin.options = options
        self.bin.value = ANY
        self.draw()

    def filtered(self) -> list[dict[str, Any]]:
        """The current model's records for the current prompt and filter, worst first."""
        where = {} if self.attr.value == NONE or self.bin.value == ANY else {self.attr.value: self.bin.value}
        return self.engine.evaluation_records(self.evaluation.value, model=self.model.value, prompt=self.prompt.value,
                                              where=where)

    # -- views --------------------------------------------------------------------------------------------
    def draw(self) -> None:
        if self.evaluation.value == NONE or not self._records:
            self.table.content = "No evaluation yet: run one below (a job), then pick it here."
            return
        rows = self.filtered()
        self.table.content = worst_table(rows)
        self.pick.options = [f"{i}: frame {r['frame_id']} instance {r['instance_id']} IoU {r['iou']:.2f}"
                             for i, r in enumerate(rows[:SHOWN])] or ["-"]
        self.plot.figure = attribute_figure(self._summary, self.plot_attr.value, self.prompt.value)
        self.plot.visible = bool(self._summary)
        if self.other.value not in (NONE, self.model.value):
            fb = self.engine.fixed_broken(self.evaluation.value, self.model.value, self.other.value,
                                          prompt=self.prompt.value)
            self.scatter.figure = scatter_figure(fb, self.model.value, self.other.value)
            self.scatter.visible = True
        else:
            self.scatter.visible = False
        self.effort.draw(self._summary, self._records, self.model.value)
        self.ui.events.record(self.client.client_id, "failures_drawn", evaluation=self.evaluation.value,
                              model=self.model.value, rows=len(rows))

    def open_selected(self) -> dict[str, Any] | None:
        """Load the picked instance's frame in the Scene and prompt it as the evaluation did."""
        rows = self.filtered()
        if not rows or self.pick.value == "-":
            return None
        r = rows[int(self.pick.value.split(":", 1)[0])]
        dataset, _ = self.engine.evaluation_dataset(self.evaluation.value)
        index = self.engine.frame_index(dataset, r["frame_id"])
        self.ui.scene.open_with_prompt(dataset, index, point=r.get("point"), box=r.get("box"))
        self.ui.events.record(self.client.client_id, "failure_opened", frame_id=r["frame_id"], index=index,
                              instance=r["instance_id"])
        return r

    def launch(self) -> int:
        dataset = self.new_dataset.value.strip() or (self.ui.state.dataset or "")
        models = list(self.ui.state.selected_models) or [self.ui.studio.base_model()]
        split = None if self.new_split.value == "all" else self.new_split.value
        prompt = "clicks" if self.new_protocol.value.startswith("clicks") else "both"
        job_id = self.engine.submit_evaluation(models, dataset, split=split, prompt=prompt,
                                               max_frames=int(self.new_max.value) or None)
        self.ui.jobs.queued(job_id, "evaluate")
        return job_id

    def send_worst(self) -> str:
        s = self.engine.failures_to_session(self.evaluation.value, self.model.value, n=int(self.n_worst.value),
                                            prompt=self.prompt.value)
        self.status.content = (f"Session **{s.name}**: {len(s.todo)} frames to annotate (Session tab: load it and "
                               "step through them).")
        self.ui.events.record(self.client.client_id, "failures_sent", session=s.name, frames=len(s.todo))
        return s.name

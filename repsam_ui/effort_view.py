"""The annotation-effort part of the Failures tab: for an evaluation run with the click protocol (`--prompt
clicks`), NoC@85 / NoC@90 per model, the mIoU-vs-clicks curve, the objects that cost most clicks, and "Replay
clicks", which loads an object's frame and replays its recorded clicks one by one through the Compare path
(each click a corrective click: the model refines its previous mask, as the protocol did).

Pure figure / table builders plus a small view class; the records come through the engine (no torch here).
"""

from __future__ import annotations

from typing import Any

import plotly.graph_objects as go

__all__ = ["EffortView", "noc_table", "clicks_figure", "costliest_table", "costliest"]

SHOWN = 15


def noc_table(effort: dict[str, Any]) -> str:
    """Markdown: one row per model with its objects, NoC@85, NoC@90, objects never reaching 90 %, mIoU@1/@5."""
    lines = [f"Clicks to 85 / 90 % IoU (RITM protocol, at most {effort.get('max_clicks', 20)} clicks; an object "
             "that never gets there counts the limit):", "",
             "| model | objects | NoC@85 | NoC@90 | never 90 % | mIoU@1 | mIoU@5 |", "|---|---|---|---|---|---|---|"]
    for m, st in effort.get("overall", {}).items():
        at = st.get("miou_at") or [float("nan")]
        lines.append(f"| {m} | {st['n']} | {st['noc85']:.2f} | {st['noc90']:.2f} | {st['fail90']} | {at[0]:.3f} | "
                     f"{at[min(4, len(at) - 1)]:.3f} |")
    return "\n".join(lines)


def clicks_figure(effort: dict[str, Any]) -> go.Figure:
    """mIoU after k clicks (k = 1..max_clicks), one line per model, with the 85 and 90 % levels dotted."""
    fig = go.Figure()
    n = int(effort.get("max_clicks", 20))
    for level in (0.85, 0.90):
        fig.add_trace(go.Scatter(x=[1, n], y=[level, level], mode="lines", hoverinfo="skip", showlegend=False,
                                 line={"color": "gray", "dash": "dot", "width": 1}))
    for m, st in effort.get("overall", {}).items():
        at = st.get("miou_at") or []
        fig.add_trace(go.Scatter(x=list(range(1, len(at) + 1)), y=at, mode="lines+markers", name=m,
                                 hovertemplate="%{x} clicks: mIoU %{y:.3f}<extra>" + m + "</extra>"))
    fig.update_layout(height=280, template="plotly_dark", paper_bgcolor="rgba(0,0,0,0)",
                      plot_bgcolor="rgba(0,0,0,0)", margin={"l": 40, "r": 10, "t": 30, "b": 40},
                      title={"text": "mIoU vs clicks", "font": {"size": 12}},
                      xaxis={"title": "clicks", "range": [0.5, n + 0.5]}, yaxis={"title": "mIoU", "range": [0, 1]},
                      legend={"orientation": "h", "y": -0.3})
    return fig


def costliest(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Click records, most clicks to 90 % first (ties: the lower final IoU first)."""
    return sorted((r for r in records if r.get("ious")), key=lambda r: (-r["noc90"], r["ious"][-1]))


def costliest_table(records: list[dict[str, Any]], *, limit: int = SHOWN) -> str:
    """Markdown table of the first `limit` click records (already costliest-first)."""
    lines = ["| # | frame | inst. | NoC@90 | IoU@1 | IoU@5 | final IoU | material |", "|---|---|---|---|---|---|---|---|"]
    for i, r in enumerate(records[:limit]):
        ious = r["ious"]
        lines.append(f"| {i} | {r['frame_id']} | {r['instance_id']} | {r['noc90']}{'' if r['reached90'] else '+'} | "
                     f"{ious[0]:.3f} | {ious[min(4, len(ious) - 1)]:.3f} | {ious[-1]:.3f} | {r.get('material', '-')} |")
    return "\n".join(lines) if records else "No click records for this model."


class EffortView:
    """NoC table, mIoU-vs-clicks plot, costliest objects and replay, inside the Failures tab (hidden until an
    evaluation with click records is loaded)."""

    def __init__(self, panel, gui) -> None:
        self.panel, self.ui = panel, panel.ui
        self._rows: list[dict[str, Any]] = []
        with gui.add_folder("Annotation effort (clicks)") as self.folder:
            self.table = gui.add_markdown("")
            self.plot = gui.add_plotly(go.Figure(), aspect=1.6)
            self.costly = gui.add_markdown("")
            self.pick = gui.add_dropdown("Object", options=["-"])
            self.replay_btn = gui.add_button("Replay clicks")
        self.folder.visible = False
        self.replay_btn.on_click(lambda _: self.ui.background(self.replay_selected, "replay clicks"))

    def draw(self, summary: dict[str, Any], records: list[dict[str, Any]], model: str) -> None:
        """Show the effort of `summary` (an evaluation's summary.json) and `model`'s costliest click records."""
        effort = summary.get("effort")
        clicks = [r for r in records if r.get("prompt") == "clicks" and r.get("model") == model]
        self.folder.visible = bool(effort) or bool(clicks)
        if not self.folder.visible:
            return
        if effort:
            self.table.content = noc_table(effort)
            self.plot.figure = clicks_figure(effort)
        self._rows = costliest(clicks)
        self.costly.content = f"**{model}**, the objects that cost most clicks:\n\n" + costliest_table(self._rows)
        self.pick.options = [f"{i}: frame {r['frame_id']} instance {r['instance_id']} ({len(r['clicks'])} clicks)"
                             for i, r in enumerate(self._rows[:SHOWN])] or ["-"]

    def replay_selected(self) -> dict[str, Any] | None:
        """Open the picked object's frame and replay its clicks in the viewport; returns its record."""
        if not self._rows or self.pick.value == "-":
            return None
        r = self._rows[int(self.pick.value.split(":", 1)[0])]
        dataset, _ = self.panel.engine.evaluation_dataset(self.panel.evaluation.value)
        index = self.panel.engine.frame_index(dataset, r["frame_id"])
        self.ui.scene.replay_clicks(dataset, index, r["clicks"])
        self.ui.events.record(self.ui.client.client_id, "clicks_replay", frame_id=r["frame_id"], index=index,
                              instance=r["instance_id"], clicks=len(r["clicks"]))
        return r

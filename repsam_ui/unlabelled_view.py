"""The label-free part of the Failures tab: rank an UNLABELLED dataset or recording ("probably wrong, annotate
first") by the failure signal `bench/bench_signals.py` validated, open a mask's frame in Compare, and send the
least confident frames to an annotation session, as "Send worst frames" does for a labelled evaluation.

The masks come from "segment everything" on frames spread over the dataset, or from an annotation session's
prompts; the engine scores them (`Engine.rank_unlabelled`; no torch here).
"""

from __future__ import annotations

from typing import Any

__all__ = ["UnlabelledView", "ranking_table", "SOURCES"]

SOURCES = {"segment everything": "everything", "a session's prompts": "session"}
SHOWN = 15


def ranking_table(rows: list[dict[str, Any]], *, limit: int = SHOWN) -> str:
    """A markdown table of the first `limit` ranked masks (least confident first)."""
    fmt = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
    lines = ["| # | frame | point | confidence | pred. IoU | stability | jitter | depth edge | depth MAD cm |",
             "|---|---|---|---|---|---|---|---|---|"]
    for i, r in enumerate(rows[:limit]):
        mad = None if r.get("depth_spread") is None else 100 * r["depth_spread"]
        lines.append(f"| {i} | {r['frame_id']} | ({r['point'][0]:.0f}, {r['point'][1]:.0f}) | {fmt(r['confidence'])} "
                     f"| {fmt(r['predicted_iou'])} | {fmt(r['stability'])} | {fmt(r['jitter'])} | "
                     f"{fmt(r['depth_boundary'])} | {fmt(mad)} |")
    return "\n".join(lines) if rows else "No masks found: try more frames or another model."


class UnlabelledView:
    """Rank an unlabelled dataset, pick a mask, open it, send the least confident frames to a session."""

    def __init__(self, panel, gui) -> None:
        self.panel, self.ui, self.engine = panel, panel.ui, panel.engine
        self._ranking: dict[str, Any] = {}
        choices = list(self.engine.ranking_choices())
        with gui.add_folder("Without labels: probably wrong, annotate first", expand_by_default=False):
            self.dataset = gui.add_text("Unlabelled dataset", initial_value="",
                                        hint="a dataset or recording under the data root; empty = the open one")
            self.source = gui.add_dropdown("Masks from", options=tuple(SOURCES))
            self.session = gui.add_text("Session (for its prompts)", initial_value="")
            self.ranking = gui.add_dropdown("Rank by", options=choices, initial_value=choices[0],
                                            hint=f"validated default: {choices[0]} (docs/failures.md)")
            self.frames = gui.add_number("Frames", initial_value=4, min=1, max=200, step=1)
            self.rank_btn = gui.add_button("Rank unlabelled frames")
            self.table = gui.add_markdown(f"Ranks by **{choices[0]}**, the signal validated on labelled domains.")
            self.pick = gui.add_dropdown("Mask", options=["-"])
            self.open_btn = gui.add_button("Open mask in Compare")
            self.n = gui.add_number("Frames to send", initial_value=5, min=1, step=1)
            self.send_btn = gui.add_button("Send least confident frames to a session")
            self.status = gui.add_markdown("")
        bg = self.ui.background
        self.rank_btn.on_click(lambda _: bg(self.rank, "rank unlabelled"))
        self.ranking.on_update(lambda _: bg(self.reorder, "reorder ranking"))
        self.open_btn.on_click(lambda _: bg(self.open_selected, "open ranked mask"))
        self.send_btn.on_click(lambda _: bg(self.send, "send ranking to session"))

    def _model(self) -> str:
        models = list(self.ui.state.selected_models) or [self.ui.studio.base_model() or "sam-tiny"]
        return models[0]

    def rank(self) -> dict[str, Any]:
        """Rank the chosen dataset's masks with the first compared model (long: runs in the background)."""
        dataset = self.dataset.value.strip() or (self.ui.state.dataset or "")
        model = self._model()
        self.status.content = f"Ranking {dataset} with {model} ..."
        r = self.engine.rank_unlabelled(dataset, model=model, source=SOURCES[self.source.value],
                                        session=self.session.value.strip(), ranking=self.ranking.value,
                                        max_frames=int(self.frames.value))
        self._show(r)
        self.status.content = ""
        self.ui.events.record(self.ui.client.client_id, "unlabelled_ranked", name=r["name"], rows=len(r["rows"]),
                              ranking=r["ranking"])
        return r

    def reorder(self) -> dict[str, Any] | None:
        """The shown ranking ordered by the newly chosen signal (from its saved signals: no model runs)."""
        if not self._ranking or self._ranking["ranking"] == self.ranking.value:
            return None
        r = self.engine.rerank(self._ranking["name"], self.ranking.value)
        self._show(r)
        self.ui.events.record(self.ui.client.client_id, "unlabelled_reordered", name=r["name"], ranking=r["ranking"])
        return r

    def _show(self, r: dict[str, Any]) -> None:
        self._ranking = r
        self.table.content = (f"**{r['model']}** on {r['dataset']}: {len(r['rows'])} masks on {len(r['frames'])} "
                              f"frames, least confident by **{r['ranking']}** first (no ground truth used):\n\n"
                              + ranking_table(r["rows"]))
        self.pick.options = [f"{i}: frame {row['frame_id']} conf. {row['confidence']:.2f}"
                             if row["confidence"] is not None else f"{i}: frame {row['frame_id']}"
                             for i, row in enumerate(r["rows"][:SHOWN])] or ["-"]

    def open_selected(self) -> dict[str, Any] | None:
        """Load the picked mask's frame and prompt it at the mask's point (every compared model segments it)."""
        if not self._ranking or self.pick.value == "-":
            return None
        row = self._ranking["rows"][int(self.pick.value.split(":", 1)[0])]
        dataset = self._ranking["dataset"]
        index = self.engine.frame_index(dataset, row["frame_id"])
        self.ui.scene.open_with_prompt(dataset, index, point=row["point"])
        self.ui.events.record(self.ui.client.client_id, "unlabelled_opened", frame_id=row["frame_id"], index=index)
        return row

    def send(self) -> str | None:
        """Put the frames of the least confident masks on an annotation session's to-annotate list."""
        if not self._ranking:
            self.status.content = "Rank a dataset first."
            return None
        s = self.engine.ranking_to_session(self._ranking["name"], n=int(self.n.value))
        self.status.content = (f"Session **{s.name}**: {len(s.todo)} frames to annotate (Session tab: load it and "
                               "step through them).")
        self.ui.events.record(self.ui.client.client_id, "unlabelled_sent", session=s.name, frames=len(s.todo))
        return s.name

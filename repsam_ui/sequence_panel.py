"""The Sequence tab: propagate the current mask through the recording, a per-object timeline of accepted /
propagated / flagged frames, jump to a flagged frame, correct it with a click, accept, resume.

Everything goes through `backend.api.Engine` (sequences, propagate, accept_frame, timeline); callbacks submit to
the studio's pool and return. Propagated masks enter the tab's annotation session marked `propagated`;
accepting a frame promotes them (and a correction replaces that object's mask there).
"""

from __future__ import annotations

__all__ = ["SequencePanel", "timeline_markdown"]

PROPAGATORS = ("auto", "memory", "flow")  # backend.sequences.memory.PROPAGATION_MODES (the UI does not import torch)
_GLYPH = {"accepted": "A", "propagated": "p", "flagged": "F", "": "·"}


def timeline_markdown(tl: dict, current: int) -> str:
    """The timeline as a monospace block: one row per object, one glyph per frame (A accepted, p propagated,
    F flagged, · none), the current frame in brackets."""
    idx = tl["indices"]
    rows = [f"**{tl['sequence']}**: {len(idx)} frames (A accepted, p propagated, F flagged)", "```"]
    for k, states in sorted(tl["objects"].items()):
        cells = [(f"[{_GLYPH[s]}]" if i == current else f" {_GLYPH[s]} ") for i, s in zip(idx, states)]
        rows.append(f"obj {k:>3} " + "".join(cells))
    rows.append("```")
    flagged = sorted({i for v in tl["flagged"].values() for i in v})
    rows.append(f"flagged frames: {', '.join(map(str, flagged)) if flagged else 'none'}")
    return "\n".join(rows)


class SequencePanel:
    """The Sequence tab's controls for one browser tab."""

    def __init__(self, ui, tab) -> None:
        self.ui = ui
        self.engine = ui.engine
        gui = ui.client.gui
        with tab:
            self.info = gui.add_markdown("Open a frame of a recording (the `sequence` domain, YCB-Video), click an "
                                         "object, then **Propagate**.")
            self.obj = gui.add_number("Object", initial_value=1, min=1, max=999, step=1,
                                      hint="which object the current mask is (a new number for a new object)")
            self.label = gui.add_text("Label", initial_value="object", hint="class label in the session")
            self.mode = gui.add_dropdown("Propagator", options=PROPAGATORS, initial_value="auto",
                                         hint="auto: SAM 2's own memory for a SAM 2 model, optical flow + the model "
                                              "for any other; memory / flow force one")
            self.prop_btn = gui.add_button("Propagate", color="blue",
                                           hint="carry the accepted masks of this frame (and the current mask) "
                                                "forward and backward until a frame is flagged")
            self.next_btn = gui.add_button("Next flagged", hint="open the next frame the stop rule flagged")
            self.accept_btn = gui.add_button("Accept frame", hint="the current mask (a correction) replaces this "
                                                                  "object's; every mask here becomes accepted")
            self.timeline = gui.add_markdown("")
        self.prop_btn.on_click(lambda _: ui.background(self.propagate, "propagating"))
        self.next_btn.on_click(lambda _: ui.background(self.next_flagged, "opening the flagged frame"))
        self.accept_btn.on_click(lambda _: ui.background(self.accept, "accepting the frame"))

    # -- helpers --------------------------------------------------------------------------------------
    def _model(self) -> str:
        models = self.ui.state.selected_models
        if not models:
            raise ValueError("no model is selected: pick one in the Compare tab")
        return models[0]

    def _current_mask(self, model: str):
        r = self.ui.state.results.get(model)
        return None if r is None or not r.mask.any() else r.mask

    def refresh(self) -> None:
        """Redraw the timeline for the current frame (a frame outside any sequence shows the hint)."""
        st = self.ui.state
        if st.dataset is None or not st.selected_models:
            return
        try:
            tl = self.engine.timeline(st.dataset, st.frame_index, model=st.selected_models[0])
        except Exception:  # noqa: BLE001 - a dataset without sequences: the tab just says so
            self.timeline.content = "This frame is not part of a sequence."
            return
        self.timeline.content = timeline_markdown(tl, st.frame_index)

    def _to_session(self, dataset: str, model: str) -> None:
        """Every propagated mask of the track into the session (status `propagated`), accepted ones as accepted."""
        session = self.ui.state.session
        if session is None:
            return
        tl = self.engine.timeline(dataset, self.ui.state.frame_index, model=model)
        for k, states in tl["objects"].items():
            for i, s in zip(tl["indices"], states):
                if s in ("propagated", "accepted"):
                    got = self.engine.sequence_mask(dataset, i, model=model, obj=k)
                    have = [a for a in session.for_frame(dataset, i) if a.obj == k]
                    if got is not None and not (have and have[0].status == "accepted" and s == "propagated"):
                        session.add(got[0], dataset=dataset, frame_index=i, label=self.label.value or "object",
                                    model=model, status=s, obj=k)

    # -- actions --------------------------------------------------------------------------------------
    def propagate(self) -> None:
        st = self.ui.state
        model, dataset, index = self._model(), st.dataset, st.frame_index
        mask = self._current_mask(model)
        obj = int(self.obj.value)
        self.info.content = f"Propagating from frame {index} with {model}..."
        done = []
        self.engine.propagate(dataset, index, model=model, masks=None if mask is None else {obj: mask},
                              on_frame=done.append, mode=str(self.mode.value))
        self._to_session(dataset, model)
        tl = self.engine.timeline(dataset, index, model=model)
        flagged = sorted({i for v in tl["flagged"].values() for i in v})
        self.info.content = f"Propagated through {len(done)} frame(s); " + \
            (f"flagged: {', '.join(map(str, flagged))}. Press **Next flagged**." if flagged else "nothing flagged.")
        self.refresh()
        self.ui.events.record(self.ui.client.client_id, "propagated", start=index, frames=len(done),
                              flagged=flagged, objects=sorted(tl["objects"]))

    def next_flagged(self) -> int | None:
        st = self.ui.state
        model = self._model()
        tl = self.engine.timeline(st.dataset, st.frame_index, model=model)
        pairs = sorted((i, k) for k, v in tl["flagged"].items() for i in v)
        if not pairs:
            self.info.content = "No flagged frame."
            return None
        i, k = next(((i, k) for i, k in pairs if i > st.frame_index), pairs[0])
        self.obj.value = int(k)
        self.info.content = f"Frame {i}: object {k} was flagged. Click it to correct, then **Accept frame** " \
                            "and **Propagate** to resume."
        self.ui.scene.open(st.dataset, i)
        self.ui.events.record(self.ui.client.client_id, "flagged_opened", index=i, obj=int(k))
        return i

    def accept(self) -> None:
        st = self.ui.state
        model, dataset, index = self._model(), st.dataset, st.frame_index
        mask = self._current_mask(model)
        obj = int(self.obj.value)
        objs = self.engine.accept_frame(dataset, index, model=model, masks=None if mask is None else {obj: mask})
        session = st.session
        if session is not None:
            session.promote(dataset, index)
            self._to_session(dataset, model)
        self.info.content = f"Frame {index}: accepted object(s) {', '.join(map(str, objs)) or 'none'}. " \
                            "**Propagate** resumes from here."
        self.refresh()
        self.ui.events.record(self.ui.client.client_id, "frame_accepted", index=index, objects=objs)

"""Session tab: the tab's annotation session (autosaved to <workspace>/annotations/<name>/), loading another
one, exporting COCO (RLE) JSON with PNG instance masks, and handing an export to the fine-tune form.
"""

from __future__ import annotations

__all__ = ["SessionPanel", "sessions_api"]

ANNOTATIONS_DIR = "annotations"


def sessions_api():
    """(AnnotationSession, list_sessions) from the engine facade (`backend.api`)."""
    from backend.api import AnnotationSession, list_sessions

    return AnnotationSession, list_sessions


class SessionPanel:
    """Owns the tab's `AnnotationSession` and the Session tab's controls."""

    def __init__(self, ui, tab, *, name: str = "default") -> None:
        self.ui = ui
        self.client = ui.client
        self.engine = ui.engine
        _, self._list = sessions_api()
        self.root = self.engine.resolve_workspace_path(ANNOTATIONS_DIR)
        gui = self.client.gui
        with tab:
            self.name = gui.add_text("Session", initial_value=name, hint="folder under <workspace>/annotations")
            self.open_btn = gui.add_button("Open or create")
            saved = self._list(self.root)
            self.saved = gui.add_dropdown("Saved sessions", options=saved or ["(none yet)"])
            self.load_btn = gui.add_button("Load selected")
            self.summary = gui.add_markdown("")
            self.undo_btn = gui.add_button("Remove last annotation")
            self.todo_info = gui.add_markdown("")
            self.next_btn = gui.add_button("Open next frame to annotate", visible=False,
                                           hint="frames the Failures tab sent here, worst first")
            with gui.add_folder("Export"):
                self.export_btn = gui.add_button("Export COCO + PNG masks", color="blue")
                self.train_btn = gui.add_button("Use as fine-tune dataset")
                self.export_info = gui.add_markdown("")
        self.open_btn.on_click(lambda _: self.ui.background(lambda: self.open(self.name.value.strip()), "open session"))
        self.load_btn.on_click(lambda _: self.ui.background(lambda: self.open(self.saved.value), "load session"))
        self.undo_btn.on_click(lambda _: self.ui.background(self._remove_last, "remove annotation"))
        self.next_btn.on_click(lambda _: self.ui.background(self.open_next, "open next frame"))
        self.export_btn.on_click(lambda _: self.ui.background(self.export, "export"))
        self.train_btn.on_click(lambda _: self.ui.background(self._to_finetune, "export for fine-tuning"))
        self.session = self.ui.studio.open_session(self.root, name)
        self.ui.state.session = self.session
        self._refresh()

    @property
    def export_dir(self):
        return self.root / self.session.name / "export"

    def open(self, name: str) -> None:
        """Switch this tab to session `name` (loaded when saved, else new)."""
        if name == "(none yet)":
            raise ValueError("no saved sessions yet: type a name and press Open or create")
        s = self.ui.studio.open_session(self.root, name)
        self.session = s
        self.ui.state.session = s
        if self.name.value != name:
            self.name.value = name
        self._refresh()
        self.ui.notify_info("Session", f"{name}: {len(s)} annotation(s)", seconds=3)
        self.ui.events.record(self.client.client_id, "session_opened", name=name, annotations=len(s))

    def accept(self, result, *, label: str, prompt: dict | None) -> None:
        """Add a model's mask for the current frame to the session (autosaved) in the background."""
        st = self.ui.state
        frame = st.frame
        dataset, index = st.dataset, st.frame_index

        def work() -> None:
            metrics = result.metrics or {}
            ann = self.session.add(result.mask, dataset=dataset, frame_index=index,
                                   frame_id=str(frame.meta.get("frame_id", index)), label=label, model=result.name,
                                   score=result.score, iou=metrics.get("iou"), prompt=prompt)
            self._refresh()
            self.ui.notify_info("Mask accepted", f"#{ann.id} '{ann.label}' from {result.label} "
                                f"({ann.area} px) saved to session {self.session.name}", color="green", seconds=3)
            self.ui.events.record(self.client.client_id, "accepted", id=ann.id, label=ann.label, model=result.name)

        self.ui.background(work, "accept mask")

    def next_todo(self) -> tuple[dict, int] | None:
        """The first listed frame without an annotation yet in this session, with its index in the dataset."""
        for t in self.session.todo:
            index = self.engine.frame_index(t["dataset"], t["frame_id"])
            if not self.session.for_frame(t["dataset"], index):
                return t, index
        return None

    def open_next(self) -> int | None:
        """Open the next frame of the to-annotate list in the Scene tab; returns its index (None: all done)."""
        nxt = self.next_todo()
        if nxt is None:
            self.ui.notify_info("Session", "every listed frame has an annotation", seconds=3)
            return None
        t, index = nxt
        self.ui.scene.open(t["dataset"], index)
        self.ui.events.record(self.client.client_id, "todo_opened", dataset=t["dataset"], index=index)
        return index

    def _remove_last(self) -> None:
        if not len(self.session):
            raise ValueError("the session has no annotations to remove")
        self.session.remove(self.session.annotations[-1].id)
        self._refresh()

    def _refresh(self) -> None:
        s = self.session
        lines = [f"**{s.name}** · {len(s)} annotation(s) · classes: {', '.join(s.categories) or '–'}  ",
                 f"`{s.path}`"]
        for a in s.annotations[-6:][::-1]:
            lines.append(f"- #{a.id} **{a.label}** · {a.dataset} frame {a.frame_index} · {a.model or 'manual'} · "
                         f"{a.area} px" + (f" · IoU {a.iou:.2f}" if a.iou is not None else ""))
        self.summary.content = "\n".join(lines)
        todo = s.todo
        self.next_btn.visible = bool(todo)
        self.todo_info.content = "" if not todo else f"**To annotate**: {len(todo)} listed frame(s)  \n" + "\n".join(
            f"- {t['dataset']} `{t['frame_id']}`: {t['note']}" for t in todo[:8])
        saved = self._list(self.root) or ["(none yet)"]
        if tuple(self.saved.options) != tuple(saved):
            self.saved.options = saved

    def export(self):
        """Export the session (COCO JSON, PNG instance masks and the RGB-D frames) to <session>/export/."""
        out = self.engine.resolve_workspace_path(self.export_dir)
        paths = self.session.export(out, frame_loader=lambda ds, i: self.engine.frame(ds, i))
        self.export_info.content = f"COCO: `{paths['coco']}`  \nmasks: `{paths['masks']}`"
        self.ui.notify_info("Exported", f"{len(self.session)} annotation(s) to {out}", color="green")
        self.ui.events.record(self.client.client_id, "exported", coco=str(paths["coco"]), dir=str(out))
        return paths

    def _to_finetune(self) -> None:
        paths = self.export()
        self.ui.jobs.use_dataset(str(paths["coco"].parent))

"""The UI of one browser tab: its state, its task runners, its `Viewport` (the 3-D view and the one path of a
click, through which the panels talk to each other) and its tabs."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import viser

from repsam_ui import colors
from repsam_ui.cka_panel import CkaPanel
from repsam_ui.compare_panel import ComparePanel
from repsam_ui.failures_panel import FailuresPanel
from repsam_ui.jobs_panel import JobsPanel
from repsam_ui.notify import notify_error, notify_info
from repsam_ui.scene_panel import ScenePanel
from repsam_ui.sequence_panel import SequencePanel
from repsam_ui.session_panel import SessionPanel
from repsam_ui.state import ClientState, LatestRunner
from repsam_ui.viewport import Viewport

__all__ = ["ClientUI", "TABS"]

log = logging.getLogger("repsam_ui")
TABS = ("Scene", "CKA", "Compare", "Sequence", "Failures", "Jobs", "Session")


class ClientUI:
    """Created in `on_client_connect` for each tab; everything here belongs to that tab only."""

    def __init__(self, studio, client: viser.ClientHandle) -> None:
        self.studio = studio
        self.client = client
        self.engine = studio.engine
        self.events = studio.events
        self.state = ClientState(client.client_id)
        self.runner = LatestRunner(studio.pool, on_error=lambda e: self.notify_error(e, "loading the frame"))
        self.seg_runner = LatestRunner(studio.pool, on_error=lambda e: self._segment_failed(e))
        self.scene = self.compare = self.cka = self.jobs = self.session = self.sequence = None
        self._prefetch = None  # the current frame's background embeddings
        self._prefetch_next = None  # the next frame's, started once the current frame's are ready
        self._closed = False
        self._timer: threading.Timer | None = None
        self.last_activity = time.monotonic()  # the tab's last prompt edit or masks
        gui = client.gui
        tabs = gui.add_tab_group()
        t = {name: tabs.add_tab(name) for name in TABS}
        self.viewport = Viewport(self, client)
        self.scene = ScenePanel(self, t["Scene"], self.viewport)
        self.compare = ComparePanel(self, t["Compare"], self.viewport)
        self.session = SessionPanel(self, t["Session"], name=studio.config.session_name)
        self.jobs = JobsPanel(self, t["Jobs"])
        self.cka = CkaPanel(self, t["CKA"])
        self.failures = FailuresPanel(self, t["Failures"])
        self.sequence = SequencePanel(self, t["Sequence"])
        self.scene.start()

    def close(self) -> None:
        self._closed = True
        self._cancel_prefetch()
        if self.jobs is not None:
            self.jobs.close()

    # -- feedback -----------------------------------------------------------------------------------------
    def notify_error(self, exc: BaseException, context: str = "") -> None:
        notify_error(self.client, exc, context=context)
        self.events.record(self.client.client_id, "error", context=context, type=type(exc).__name__,
                           message=str(exc))

    def notify_info(self, title: str, body: str, *, color: str = "blue", seconds: float = 5.0) -> None:
        notify_info(self.client, title, body, color=color, seconds=seconds)

    def background(self, fn: Callable[[], object], context: str) -> None:
        """Run `fn` on the studio's pool; a raised error becomes a notification saying what to do."""

        def run() -> None:
            try:
                fn()
            except Exception as e:  # noqa: BLE001 - shown to the user
                self.notify_error(e, context)

        self.studio.pool.submit(run)

    def _segment_failed(self, exc: BaseException) -> None:
        self.compare.status.content = f"**Segmentation failed:** {exc}"
        self.notify_error(exc, "segmenting")

    # -- wiring between panels ----------------------------------------------------------------------------
    def model_color(self, name: str) -> tuple[int, int, int]:
        names = [m.name for m in self.studio.models()]
        return colors.model_color(names.index(name) if name in names else len(names))

    def on_frame_loaded(self) -> None:
        self.last_activity = time.monotonic()
        self.viewport.clear_results()
        if self.sequence is not None:
            self.background(self.sequence.refresh, "the sequence timeline")
        self.scene.say("Click the cloud or the image: **positive** point; **Alt+click**: negative; "
                       "**Shift+drag**: box.")
        self.prefetch_frame()

    # -- background embeddings ----------------------------------------------------------------------------
    def _cancel_prefetch(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        for job in (self._prefetch, self._prefetch_next):
            if job is not None:
                job.cancel()
        self._prefetch = self._prefetch_next = None

    def prefetch_frame(self) -> None:
        """Embed the current frame for every selected model in the background (work for a frame this tab has
        left is cancelled); once they are ready, the next frame's are prefetched."""
        with self.state.lock:
            frame, gen, models = self.state.frame, self.state.frame_gen, list(self.state.selected_models)
            dataset, index, n = self.state.dataset, self.state.frame_index, self.state.n_frames
        self._cancel_prefetch()
        if frame is None or not models or self._closed:
            return
        job = self.engine.prefetch(frame, models)
        self._prefetch = job

        def ready(job) -> None:
            self.events.record(self.client.client_id, "embeddings_ready", frame_gen=gen, index=index,
                               models=sorted(job.done), ready_ms=job.ready_ms,
                               computed={k: v for k, v in job.done.items() if v > 0},
                               errors={k: str(e) for k, e in job.errors.items()})
            if index + 1 < n and self.state.frame_gen == gen and not self._closed:
                self._when_quiet(lambda: self.background(
                    lambda: self._prefetch_following(dataset, index + 1, gen, models), "prefetch"), gen)

        job.on_ready(ready)

    def _when_quiet(self, fn: Callable[[], None], gen: int) -> None:
        """Run `fn` once this tab has had no click for `prefetch_next_after_s` (and still shows frame `gen`)."""
        if self.state.frame_gen != gen or self._closed:
            return
        left = self.studio.config.prefetch_next_after_s - (time.monotonic() - self.last_activity)
        if left <= 0:
            fn()
            return
        t = threading.Timer(left + 0.05, lambda: self._when_quiet(fn, gen))
        t.daemon = True
        self._timer = t
        t.start()

    def _prefetch_following(self, dataset: str, index: int, gen: int, models: list[str]) -> None:
        if self.state.frame_gen != gen or self._closed:
            return
        frame = self.engine.frame(dataset, index)
        if self.state.frame_gen != gen:
            return
        job = self.engine.prefetch(frame, models, background=True)
        self._prefetch_next = job
        job.on_ready(lambda j: self.events.record(self.client.client_id, "next_frame_prefetched", index=index,
                                                  ready_ms=j.ready_ms))

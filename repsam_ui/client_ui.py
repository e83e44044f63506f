"""The UI of one browser tab: its state, its task runners, its five tabs, and the wiring between the panels."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

from repsam_ui import colors
from repsam_ui.cka_panel import CkaPanel
from repsam_ui.compare_panel import ComparePanel
from repsam_ui.jobs_panel import JobsPanel
from repsam_ui.notify import notify_error, notify_info
from repsam_ui.scene_panel import ScenePanel
from repsam_ui.session_panel import SessionPanel
from repsam_ui.state import ClientState, LatestRunner

__all__ = ["ClientUI", "TABS"]

log = logging.getLogger("repsam_ui")
TABS = ("Scene", "CKA", "Compare", "Jobs", "Session")


class ClientUI:
    """Created in `on_client_connect` for each tab; everything here belongs to that tab only."""

    def __init__(self, studio, client) -> None:
        self.studio = studio
        self.client = client
        self.engine = studio.engine
        self.events = studio.events
        self.state = ClientState(client.client_id)
        self.runner = LatestRunner(studio.pool, on_error=lambda e: self.notify_error(e, "loading the frame"))
        self.seg_runner = LatestRunner(studio.pool, on_error=lambda e: self._segment_failed(e))
        self.scene = self.compare = self.cka = self.jobs = self.session = None
        gui = client.gui
        tabs = gui.add_tab_group()
        t = {name: tabs.add_tab(name) for name in TABS}
        self.scene = ScenePanel(self, t["Scene"])
        self.compare = ComparePanel(self, t["Compare"])
        self.session = SessionPanel(self, t["Session"], name=studio.config.session_name)
        self.jobs = JobsPanel(self, t["Jobs"])
        self.cka = CkaPanel(self, t["CKA"])
        self.scene.start()

    def close(self) -> None:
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
        self.compare._show({}, self.state.prompt_gen)
        self.scene.prompt_info.content = "Click the cloud or the image: **positive** point; **Alt+click**: " \
                                         "negative; **Shift+drag**: box."

    def on_prompt_changed(self, t0: float | None = None) -> None:
        self.compare.run(time.perf_counter() if t0 is None else t0)

    def on_results(self) -> None:
        self.scene.refresh_colors()
        self.scene.refresh_image()

"""The studio process: one viser server, one engine, and a `ClientUI` per connected browser tab.

Shared on purpose (one per studio): the engine (embedding cache, job queue), the worker pool that runs the
tabs' background work, the job watcher and the model / dataset catalogues. Everything a tab looks at lives in
its own `ClientUI`.
"""

from __future__ import annotations

import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import viser

from backend.config_json import JsonConfig, require_int, require_number, require_str
from repsam_ui.client_ui import ClientUI
from repsam_ui.jobs_panel import JobWatcher
from repsam_ui.session_panel import sessions_api
from repsam_ui.state import EventLog

__all__ = ["StudioConfig", "Studio"]

log = logging.getLogger("repsam_ui")


@dataclass
class StudioConfig(JsonConfig):
    """UI settings (the engine has its own `EngineConfig`). Each field's help is also its `python app.py` flag's."""

    max_display_points: int = field(default=200_000, metadata={
        "help": "points sent to a browser per frame (the full cloud stays on the server for picking)"})
    job_poll_s: float = field(default=0.5, metadata={"help": "how often the job list refreshes, seconds"})
    session_name: str = field(default="default", metadata={"help": "annotation session each new tab starts in"})
    workers: int = field(default=4, metadata={
        "help": "threads running the tabs' background work (loads, segmentation, exports)"})
    prefetch_next_after_s: float = field(default=8.0, metadata={
        "help": "the next frame's embeddings are computed once the current frame's are ready and the tab has had no "
                "click for this long, seconds (a person still clicking on this frame gets the cores)"})

    def __post_init__(self) -> None:
        c = "StudioConfig"
        require_int(self.max_display_points, c, "max_display_points", lo=1000, hi=10**8)
        require_number(self.job_poll_s, c, "job_poll_s", lo=1e-3, hi=3600)
        require_str(self.session_name, c, "session_name", empty_ok=False, max_len=255)
        require_number(self.prefetch_next_after_s, c, "prefetch_next_after_s", lo=0, hi=10**6)
        require_int(self.workers, c, "workers", lo=2, hi=256)  # loads and segmentation overlap


class Studio:
    """Runs the studio on `host:port` (port 0 = any free port) for `engine` until `stop()`."""

    def __init__(self, engine, *, host: str = "127.0.0.1", port: int = 8080, config: StudioConfig | None = None,
                 label: str = "RepSAM Studio") -> None:
        self.engine = engine
        self.config = config or StudioConfig()
        self.events = EventLog()
        self.pool = ThreadPoolExecutor(max_workers=self.config.workers, thread_name_prefix="studio")
        self._lock = threading.RLock()
        self._datasets = None
        self._models = None
        self._launched: dict[int, int] = {}  # job id -> client id that launched it
        self._terminal: set[int] = set()
        self._primed = False
        self._sessions: dict[tuple[str, str], object] = {}
        self._hold: tuple[threading.Event, float] | None = None  # (ready, deadline): see hold_new_tabs
        self.clients: dict[int, ClientUI] = {}
        self.watcher = JobWatcher(engine, interval=self.config.job_poll_s)
        self.watcher.add_listener(self._on_jobs, last=True)
        self.server = viser.ViserServer(host=host, port=port, label=label, verbose=False)
        self.server.gui.configure_theme(control_width="large", show_share_button=False, dark_mode=True,
                                        brand_color=(51, 154, 240))
        self.server.initial_camera.up = (0.0, 0.0, 1.0)
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)
        self.watcher.start()

    @property
    def host(self) -> str:
        return self.server.get_host()

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        host = self.host
        return f"http://{'127.0.0.1' if host in ('0.0.0.0', '') else host}:{self.port}"

    def stop(self) -> None:
        """Stop the watcher, the viser server and the pool (the engine is the caller's to close)."""
        self.watcher.stop()
        for ui in list(self.clients.values()):
            ui.close()
        self.server.stop()
        self.pool.shutdown(wait=False, cancel_futures=True)

    def hold_new_tabs(self, ready: threading.Event, *, timeout_s: float = 180.0) -> None:
        """Build a new tab's UI only once `ready` is set (at most `timeout_s` from now); meanwhile the page says
        that the models are loading. app.py holds tabs on its warm start, so the first click a page can take is
        answered from models and embeddings already there (the page itself loads meanwhile)."""
        self._hold = (ready, time.monotonic() + timeout_s)

    def _wait_until_warm(self, client) -> None:
        hold = self._hold
        if hold is None or hold[0].is_set():
            return
        note = client.gui.add_markdown("**Loading the models…** the first start imports torch and embeds the first "
                                       "frame; the scene appears when a click can be answered at once.")
        t0 = time.perf_counter()
        hold[0].wait(max(0.0, hold[1] - time.monotonic()))
        note.remove()
        self.events.record(client.client_id, "held", ms=(time.perf_counter() - t0) * 1e3, ready=hold[0].is_set())

    # -- clients ------------------------------------------------------------------------------------------
    def _connect(self, client) -> None:
        self._wait_until_warm(client)
        if client.client_id not in self.server.get_clients():
            return  # the page was closed while it waited
        try:
            ui = ClientUI(self, client)
        except Exception:
            log.exception("building the UI of client %s failed", client.client_id)
            raise
        with self._lock:
            self.clients[client.client_id] = ui
        self.events.record(client.client_id, "connected")

    def _disconnect(self, client) -> None:
        with self._lock:
            ui = self.clients.pop(client.client_id, None)
        if ui is not None:
            ui.close()
        self.events.record(client.client_id, "disconnected")

    # -- shared catalogues --------------------------------------------------------------------------------
    def datasets(self, *, refresh: bool = False) -> list:
        """`engine.list_datasets()`, cached (every tab's pickers use it)."""
        with self._lock:
            if self._datasets is None or refresh:
                try:
                    self._datasets = list(self.engine.list_datasets())
                except Exception:  # noqa: BLE001 - an unreadable data root must not stop the studio
                    log.exception("listing datasets failed")
                    self._datasets = []
            return list(self._datasets)

    def models(self, *, refresh: bool = False) -> list:
        """The models a tab can compare (`engine.list_models()`, cached until `refresh_models`)."""
        with self._lock:
            if self._models is None or refresh:
                self._models = list(self.engine.list_models())
            return list(self._models)

    def refresh_models(self) -> list[str]:
        """Re-read the model list; every tab gets checkboxes for new models. Returns the new names."""
        before = {m.name for m in self.models()}
        after = self.models(refresh=True)
        new = [m.name for m in after if m.name not in before]
        for ui in list(self.clients.values()):
            try:
                ui.compare.sync_models()
            except Exception:  # noqa: BLE001
                log.exception("updating the model list of client %s failed", ui.client.client_id)
        return new

    def base_model(self) -> str | None:
        """The first configured model that is a registry name (what CKA and fine-tunes start from)."""
        for m in self.engine.config.models:
            if "/" not in m and not m.endswith((".pth", ".safetensors")):
                return m
        return None

    def open_session(self, root: Path, name: str):
        """The one `AnnotationSession` object of `root/name` (shared by every tab that opens it, so two tabs
        annotating the same session never overwrite each other's autosaves)."""
        Session, _ = sessions_api()
        key = (str(Path(root).resolve()), name)
        with self._lock:
            if key not in self._sessions:
                self._sessions[key] = Session.open_or_create(root, name)
            return self._sessions[key]

    def launched(self, job_id: int, client_id: int) -> None:
        with self._lock:
            self._launched[job_id] = client_id

    # -- job transitions ----------------------------------------------------------------------------------
    def _on_jobs(self, jobs: list, changed: list[int]) -> None:
        if not self._primed:  # jobs that ended before this studio started are history, not news
            self._terminal |= {j.id for j in jobs if j.done}
            self._primed = True
            return
        for j in jobs:
            if j.done and j.id not in self._terminal:
                self._terminal.add(j.id)
                self._job_finished(j)

    def _job_finished(self, j) -> None:
        state = j.state.value
        new = []
        if state == "succeeded" and j.kind == "finetune":
            new = self.refresh_models()
        if state == "succeeded" and j.kind == "cka":
            launcher = self._launched.get(j.id)
            for ui in list(self.clients.values()):
                newest = ui.client.client_id == launcher
                ui.background(lambda ui=ui, newest=newest: ui.cka.refresh(select_newest=newest), "load CKA reports")
        self.events.record(self._launched.get(j.id), "job_done", id=j.id, kind=j.kind, state=state, new_models=new)
        ui = self.clients.get(self._launched.get(j.id, -1))
        if ui is None:
            return
        if state == "succeeded":
            extra = f" New model: {', '.join(new)} (tick it in the Compare tab)." if new else ""
            ui.notify_info(f"Job #{j.id} {j.kind} finished", f"{j.message or 'done'}.{extra}", color="green",
                           seconds=8)
        elif state == "failed":
            ui.notify_info(f"Job #{j.id} {j.kind} failed",
                           f"{j.error or j.message}. The log tail is in the Jobs tab (Watch); fix the setting "
                           "and launch again.", color="red", seconds=15)

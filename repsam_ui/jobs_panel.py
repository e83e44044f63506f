"""Jobs tab: forms that launch a fine-tune or a CKA analysis, and the shared job list with progress bars, a live
loss curve (uPlot), cancel and the log tail.

`JobWatcher` (one per studio, shared on purpose) polls the engine's job store from its own thread and tells
every tab's `JobsPanel` what changed; callbacks only submit jobs and return.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from collections.abc import Callable

import numpy as np

from backend.api import (AdapterConfig, DepthConfig, FinetuneConfig, JobStatus, LossConfig, MissingReportError,
                         RepSAMError, method_uses_rank_plan, studio_methods)

__all__ = ["JobWatcher", "JobsPanel", "finetune_config", "method_defaults", "run_name", "METHODS", "RANK_STRATEGIES"]

log = logging.getLogger("repsam_ui")

METHODS = studio_methods()  # the method registry's (backend.models.methods), in its order
RANK_STRATEGIES = ("regimes", "proportional", "uniform", "inverted", "random")
SHOWN_JOBS = 8


def run_name(method: str, dataset: str, *, depth_fusion: bool, when: float | None = None) -> str:
    """A run folder name that says what was trained on what, unique per launch: lora-depth-transparent-1214-181502.

    An exported annotation session (<workspace>/annotations/<name>/export) is named session-<name>.
    """
    p = Path(dataset)
    ds = f"session-{p.parent.name}" if p.name == "export" and p.parent.parent.name == "annotations" else p.name
    ds = "".join(c if c.isalnum() or c in "-_." else "-" for c in ds) or "data"
    stamp = time.strftime("%m%d-%H%M%S", time.localtime(when))
    return f"{method}{'-depth' if depth_fusion else ''}-{ds}-{stamp}"


def finetune_config(*, method: str, dataset: str, steps: int, epochs: int | None, depth_fusion: bool,
                    edge_loss: bool, edge_lambda: float, rank: int = 8, ranks: dict[int, int] | None = None,
                    max_frames: int | None = None, model: str = "sam-tiny", run_name: str = "") -> FinetuneConfig:
    """The `FinetuneConfig` the launch form describes (validated here: a bad field raises `ConfigError`)."""
    return FinetuneConfig(
        run_name=run_name, model=model, dataset=dataset, steps=int(steps), epochs=int(epochs) if epochs else None,
        adapter=AdapterConfig(method=method, rank=int(rank), ranks=ranks or None),
        depth=DepthConfig(enabled=bool(depth_fusion)),
        loss=LossConfig(edge_weight=float(edge_lambda) if edge_loss else 0.0),
        ckpt_every=max(1, int(steps)), warmup=min(20, max(0, int(steps) // 10)),
        max_train_frames=int(max_frames) if max_frames else None,
        max_val_frames=int(max_frames) if max_frames else None)


def method_defaults(method: str, *, has_depth: bool) -> dict:
    """Launch-form defaults that follow the method: RepSAM (a method whose ranks come from a CKA plan) fuses depth
    when the dataset has it."""
    plan = method_uses_rank_plan(method)
    return {"depth_fusion": plan and has_depth, "show_ranks": plan}


class JobWatcher:
    """Polls `engine.jobs()` every `interval` s and calls listeners with (jobs newest first, changed ids)."""

    def __init__(self, engine, *, interval: float = 0.5, limit: int = 30) -> None:
        self.engine = engine
        self.interval = interval
        self.limit = limit
        self._listeners: list[Callable] = []
        self._last: list[Callable] = []  # called after the others (the studio's: its events follow the tabs)
        self._lock = threading.Lock()
        self._snapshot: dict[int, object] = {}
        self._poll_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="studio-jobs", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)

    def add_listener(self, fn: Callable, *, last: bool = False) -> None:
        with self._lock:
            (self._last if last else self._listeners).append(fn)

    def remove_listener(self, fn: Callable) -> None:
        with self._lock:
            if fn in self._listeners:
                self._listeners.remove(fn)

    def jobs(self) -> list:
        with self._lock:
            return sorted(self._snapshot.values(), key=lambda j: -j.id)

    def poll(self) -> None:
        """One poll (the thread's loop body; a submit calls it at once). Polls never overlap."""
        with self._poll_lock:
            self._poll()

    def _poll(self) -> None:
        jobs = self.engine.jobs(limit=self.limit)
        with self._lock:
            changed = [j.id for j in jobs if self._snapshot.get(j.id) != j]
            self._snapshot = {j.id: j for j in jobs}
            listeners = list(self._listeners) + list(self._last)
        for fn in listeners:
            try:
                fn(jobs, changed)
            except Exception:  # noqa: BLE001 - one broken tab must not stop the others' updates
                log.exception("job listener failed")

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.poll()
            except Exception:  # noqa: BLE001 - e.g. the database is briefly locked; try again
                log.exception("polling jobs failed")
            self._stop.wait(self.interval)


class JobsPanel:
    """The Jobs tab of one client."""

    def __init__(self, ui, tab) -> None:
        self.ui = ui
        self.client = ui.client
        self.engine = ui.engine
        self._rows: dict[int, dict] = {}
        self._watched: int | None = None
        self._curve: tuple[list, list] = ([], [])
        self._curve_seq = 0
        gui = self.client.gui
        datasets = ["toy", *[d.name for d in ui.studio.datasets()]]
        with tab:
            with gui.add_folder("Launch a fine-tune"):
                self.method = gui.add_dropdown("Method", options=METHODS, initial_value="repsam")
                self.dataset = gui.add_dropdown("Target dataset", options=datasets,
                                                initial_value=datasets[1] if len(datasets) > 1 else "toy")
                self.strategy = gui.add_dropdown("Ranks", options=RANK_STRATEGIES, initial_value="regimes",
                                                 hint="RepSAM rank allocation from the CKA report")
                self.depth = gui.add_checkbox("Depth fusion", initial_value=False,
                                              hint="on by default for RepSAM when the dataset has depth")
                self.edge = gui.add_checkbox("Edge loss", initial_value=True)
                self.edge_lambda = gui.add_number("Edge λ", initial_value=0.5, min=0.0, max=10.0, step=0.05)
                self.steps = gui.add_number("Steps", initial_value=200, min=1, max=100000, step=1)
                self.epochs = gui.add_number("Epochs (0 = use steps)", initial_value=0, min=0, max=1000, step=1)
                self.max_frames = gui.add_number("Max frames (0 = all)", initial_value=0, min=0, max=100000, step=1)
                self.launch_btn = gui.add_button("Launch fine-tune", color="green")
                self.need_cka = gui.add_markdown("", visible=False)
                self.need_cka_btn = gui.add_button("Run the CKA analysis RepSAM needs", visible=False,
                                                   hint="a CKA job of the base model on the chosen target")
            with gui.add_folder("Launch a CKA analysis", expand_by_default=False):
                names = datasets[1:] or ["(no datasets)"]
                src = next((n for n in names if n.rstrip("/").endswith("natural")), names[0])
                tgt = next((n for n in names if n.rstrip("/").endswith("transparent")), names[-1])
                self.cka_source = gui.add_dropdown("Source", options=names, initial_value=src,
                                                   hint="the natural-image domain SAM was trained on")
                self.cka_target = gui.add_dropdown("Target", options=names, initial_value=tgt)
                self.cka_images = gui.add_number("Images per domain", initial_value=40, min=2, max=5000, step=1)
                self.cka_seeds = gui.add_number("Seeds", initial_value=5, min=1, max=20, step=1)
                self.cka_btn = gui.add_button("Compute CKA")
            self.list_folder = gui.add_folder("Jobs")
            with self.list_folder:
                self.suites = gui.add_markdown("", visible=False)  # experiment suites run as cell jobs
                self.empty = gui.add_markdown("_no jobs yet_")
            with gui.add_folder("Watch"):
                self.watch = gui.add_dropdown("Job", options=["(none)"])
                self.curve = gui.add_uplot((np.array([0.0, 1.0]), np.array([np.nan, np.nan])),
                                           ({"label": "step"}, {"label": "loss", "stroke": "#d9480f", "width": 2}),
                                           scales={"x": {"time": False, "auto": True}, "y": {"auto": True}},
                                           axes=({"label": "step"}, {"label": "loss"}),
                                           title="loss", aspect=1.8)
                self.log = gui.add_markdown("")
        self.launch_btn.on_click(lambda _: self.ui.background(self.launch_finetune, "launch fine-tune"))
        self.need_cka_btn.on_click(lambda _: self.ui.background(self._launch_needed_cka, "launch CKA"))
        self.method.on_update(lambda _: self.ui.background(self.apply_method_defaults, "launch defaults"))
        self.dataset.on_update(lambda _: self.ui.background(self.apply_method_defaults, "launch defaults"))
        self.cka_btn.on_click(lambda _: self.ui.background(
            lambda: self.launch_cka(self.cka_source.value, self.cka_target.value), "launch CKA"))
        self.watch.on_update(lambda _: self._watch(self.watch.value))
        self.ui.studio.watcher.add_listener(self.on_jobs)
        self.ui.background(self.apply_method_defaults, "launch defaults")

    def apply_method_defaults(self) -> None:
        """Set the form's defaults for the chosen method and dataset (RepSAM: depth fusion when it has depth)."""
        method = self.method.value
        d = method_defaults(method, has_depth=self.engine.has_depth(self._dataset_path(self.dataset.value)))
        self.depth.value = d["depth_fusion"]
        self.strategy.visible = d["show_ranks"]
        if not d["show_ranks"]:
            self.need_cka.visible = self.need_cka_btn.visible = False
        self.ui.events.record(self.client.client_id, "launch_defaults", method=method, **d)

    def close(self) -> None:
        self.ui.studio.watcher.remove_listener(self.on_jobs)

    def use_dataset(self, path: str) -> None:
        """Offer `path` (e.g. an exported session) as the fine-tune target and select it."""
        if path not in self.dataset.options:
            self.dataset.options = [*self.dataset.options, path]
        self.dataset.value = path
        self.ui.notify_info("Fine-tune dataset", f"{path} selected in the Jobs tab", seconds=4)

    # -- launching ----------------------------------------------------------------------------------------
    def _dataset_path(self, name: str) -> str:
        """What a job config names: "toy", an exported session under the workspace, or a data-root dataset."""
        if name == "toy":
            return name
        try:
            return str(self.engine.resolve_workspace_path(name)) if Path(name).is_absolute() else \
                str(self.engine.resolve_data_path(name))
        except RepSAMError:  # not in the workspace: it must be under the data root
            return str(self.engine.resolve_data_path(name))

    def launch_finetune(self) -> int | None:
        """Queue the fine-tune the form describes; RepSAM without a CKA report of the base model offers to run one."""
        method = self.method.value
        model = self.ui.studio.base_model() or "sam-tiny"
        ranks = None
        if method_uses_rank_plan(method):
            try:
                ranks = dict(self.engine.rank_plan(model, self.strategy.value).ranks)
            except MissingReportError as e:
                self.need_cka.content = f"**RepSAM needs a CKA report of {model}.** {e}"
                self.need_cka.visible = self.need_cka_btn.visible = True
                raise
        self.need_cka.visible = self.need_cka_btn.visible = False
        dataset = self._dataset_path(self.dataset.value)
        cfg = finetune_config(method=method, dataset=dataset, model=model.removeprefix("random:"),
                              run_name=run_name(method, dataset, depth_fusion=self.depth.value),
                              steps=int(self.steps.value), epochs=int(self.epochs.value) or None,
                              depth_fusion=self.depth.value, edge_loss=self.edge.value,
                              edge_lambda=float(self.edge_lambda.value), ranks=ranks,
                              max_frames=int(self.max_frames.value) or None)
        job_id = self.engine.submit_finetune(cfg)
        return self.queued(job_id, "finetune")

    def _launch_needed_cka(self) -> int:
        src = self.cka_source.value
        tgt = self.dataset.value if self.dataset.value != "toy" else self.cka_target.value
        return self.launch_cka(src, tgt)

    def launch_cka(self, source: str, target: str) -> int:
        cfg = {"source": self._dataset_path(source), "target": self._dataset_path(target),
               "n_images": int(self.cka_images.value), "seeds": int(self.cka_seeds.value)}
        model = self.ui.studio.base_model()
        if model:
            cfg["model"] = model
        return self._submit("cka", cfg)

    def _submit(self, kind: str, cfg: dict) -> int:
        return self.queued(self.engine.submit_job(kind, cfg), kind)

    def queued(self, job_id: int, kind: str) -> int:
        """Announce a job this tab submitted (notification, event, the Jobs list follows it); returns its id."""
        self.ui.studio.launched(job_id, self.client.client_id)
        self.ui.notify_info(f"{kind} job #{job_id} queued", "Follow it in the Jobs tab.", color="green", seconds=4)
        self.ui.events.record(self.client.client_id, "job_submitted", id=job_id, kind=kind,
                              config=self.engine.job(job_id).config)
        self.ui.studio.watcher.poll()
        return job_id

    # -- the list -----------------------------------------------------------------------------------------
    def on_jobs(self, jobs: list[JobStatus], changed: list[int]) -> None:
        gui = self.client.gui
        shown = jobs[:SHOWN_JOBS]
        ids = [j.id for j in shown]
        for jid in [i for i in self._rows if i not in ids]:
            for h in self._rows.pop(jid).values():
                h.remove()
        self.empty.visible = not shown
        cells = {j.id for j in jobs if j.kind == "experiment_cell"}
        if cells and (set(changed) & cells or not self.suites.visible):
            self._show_suites()
        for j in shown:
            row = self._rows.get(j.id)
            if row is None:
                with self.list_folder:
                    row = {"text": gui.add_markdown(""),
                           "bar": gui.add_progress_bar(0.0, animated=True),
                           "cancel": gui.add_button(f"Cancel #{j.id}", color="red")}
                row["cancel"].on_click(lambda _, jid=j.id: self.ui.background(
                    lambda: self.engine.cancel_job(jid), f"cancel job {jid}"))
                self._rows[j.id] = row
                changed = [*changed, j.id]
            if j.id in changed:
                self._update_row(row, j)
        opts = [f"#{j.id} {j.kind}" for j in shown] or ["(none)"]
        if tuple(self.watch.options) != tuple(opts):
            self.watch.options = opts
        if self._watched is None and shown:
            self._watch(opts[0])
        if self._watched is not None:
            self._refresh_watch(self._watched in changed)

    def _show_suites(self) -> None:
        """One line per experiment suite in the queue: cells done / running / queued / failed and the ETA."""
        lines = [f"- {p['line']}" for p in self.engine.suite_progress()[:5]]
        self.suites.content = "**Experiment suites**  \n" + "\n".join(lines) if lines else ""
        self.suites.visible = bool(lines)

    def _update_row(self, row: dict, j) -> None:
        state = j.state.value
        msg = j.error if state == "failed" and j.error else j.message
        colour = {"succeeded": "green", "failed": "red", "cancelled": "gray", "running": "blue"}.get(state, "yellow")
        step = f" · step {j.step}" if j.step is not None else ""
        row["text"].content = f"**#{j.id} {j.kind}** · {state}{step} · {int(round(100 * j.progress))}%  \n" \
                              f"<small>{(msg or '').strip()[:160]}</small>"
        row["bar"].value = 100.0 * float(j.progress) if state != "succeeded" else 100.0
        row["bar"].animated = state == "running"
        row["bar"].color = colour
        row["cancel"].visible = not j.done

    def _watch(self, value: str) -> None:
        if not value.startswith("#"):
            return
        jid = int(value[1:].split()[0])
        if jid != self._watched:
            self._watched = jid
            self._curve = ([], [])
            self._curve_seq = 0
            if self.watch.value != value:
                self.watch.value = value
        self._refresh_watch(True)

    def _refresh_watch(self, log_too: bool) -> None:
        jid = self._watched
        pts = self.engine.job_metrics(jid, name="loss", after=self._curve_seq)
        if pts:
            xs, ys = self._curve
            for p in pts:
                xs.append(float(p.step))
                ys.append(float(p.value))
            self._curve_seq = pts[-1].seq
            x = np.asarray(xs)
            y = np.asarray(ys)
            if len(x) == 1:
                x, y = np.array([x[0], x[0] + 1]), np.array([y[0], np.nan])
            self.curve.data = (x, y)
        if log_too:
            lines = self.engine.job_log(jid, lines=12)
            text = "\n".join(line[-120:] for line in lines) or "(no log yet)"
            self.log.content = f"```\n{text}\n```"


"""What several test files share: a random sam-tiny, engines and studios on tiny data with the session's models and
embeddings, polling with a timeout, and the object points the studio tests click.

Conventions (docs/maintaining.md, "Tests"): nothing sleeps for a fixed time (wait on an event, or poll with
`wait_until`), nothing asserts a wall-clock bound (speed targets belong in bench/), and a model is loaded once per
test session and only read by the tests that share it.
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["SharedModels", "largest_object_point", "make_engine", "make_studio", "object_point",
           "random_sam_tiny", "wait_until", "world"]


# ---- models ---------------------------------------------------------------------------------------------------
def random_sam_tiny(seed: int = 0):
    """A random-init sam-tiny (seeded; the global RNG is untouched), on one torch thread: the tests' toy model."""
    import torch

    from backend.models.loading import random_model

    torch.set_num_threads(1)
    return random_model("sam-tiny", seed=seed)


class SharedModels:
    """Base models loaded once per test session and handed to every engine a test makes (`make_engine`).

    The engines attach the shipped adapters (the same weights in every workspace) to the shared base once. A base
    that got anything else during a test (a run of that test's workspace, whose name another workspace may reuse
    with other weights) is dropped by `release`, so the next test loads its own.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._bases: dict[str, tuple[Any, threading.Lock]] = {}
        self.loads = 0  # how many times a base was loaded (the tests of this module check that it is shared)

    def base(self, name: str, load: Callable[[str], tuple[Any, threading.Lock]]) -> tuple[Any, threading.Lock]:
        """(handle, lock) of base `name`, loaded with `load(name)` the first time."""
        with self._lock:
            if name not in self._bases:
                self._bases[name] = load(name)
                self.loads += 1
            return self._bases[name]

    def release(self) -> None:
        """After a test: forget every base that carries an adapter or fusion head besides the shipped ones."""
        from backend.models.catalog import shipped_adapter_dirs

        shipped = {f"sam-tiny+{label.lower()}" for label in shipped_adapter_dirs()}
        with self._lock:
            for name, (handle, _) in list(self._bases.items()):
                if set(handle.adapters) - shipped or set(handle.fusions) - shipped:
                    del self._bases[name]


def _share_bases(engine, models: SharedModels) -> None:
    """Make `engine` take its base models from `models` (loading a missing one the engine's own way)."""
    own = engine._base
    engine._base = lambda name: models.base(name, own)


def make_engine(data_root: Path, workspace: Path, *, shared: SharedModels | None = None,
                embeddings: Path | None = None, **config: Any):
    """A real `Engine` on `data_root` with its own `workspace`.

    Args:
        shared: the session's base models (None: the engine loads its own).
        embeddings: a folder of image embeddings shared by the tests (the engine's on-disk cache points there;
            its writes are atomic, so engines in one session may share it); None: the workspace's own, empty.
        config: further `EngineConfig` fields (`models`: which it offers).
    """
    from backend.api import Engine, EngineConfig

    workspace = Path(workspace)
    if embeddings is not None:
        (workspace / "cache").mkdir(parents=True, exist_ok=True)
        (workspace / "cache" / "embeddings").symlink_to(Path(embeddings).resolve(), target_is_directory=True)
    engine = Engine(EngineConfig(data_root=data_root, workspace=workspace, **config))
    if shared is not None:
        _share_bases(engine, shared)
    return engine


def make_studio(engine, **config: Any):
    """A real `Studio` (viser server) on a free port; `config`: `StudioConfig` fields."""
    from repsam_ui.server import Studio, StudioConfig

    return Studio(engine, port=0, config=StudioConfig(**config))


def checkpoint_runs_everywhere(path: Path, dataset: Path, tmp_path: Path, *, beside: tuple[str, ...] = (),
                               listed: bool = False) -> None:
    """A checkpoint file of another model family is scored by `python -m backend.evaluation` (box prompts on every
    frame of `dataset`, IoUs in [0, 1] under its path's name) and segments a frame through the Engine, side by side
    with the models `beside` in one call (masks at the frame's size, finite scores); `listed`: the Engine's model
    list offers them all too."""
    import json

    from backend.api import Engine, EngineConfig
    from backend.data import open_dataset
    from backend.evaluation.__main__ import run
    from backend.models.prompt import Prompt

    out = tmp_path / "ev"
    assert run(["--model", str(path), "--dataset", str(dataset), "--split", "all", "--prompt", "box",
                "--out", str(out)]) == 0
    recs = [json.loads(line) for line in (out / "instances.jsonl").read_text().splitlines()]
    scored = [r for r in recs if not r.get("empty")]
    assert scored and all(0.0 <= r["iou"] <= 1.0 for r in scored) and {r["model"] for r in scored} == {str(path)}
    frame = next(f for f in open_dataset(dataset) if (f.instances > 0).any())
    models = (str(path), *beside)
    engine = Engine(EngineConfig(data_root=dataset.parent, workspace=tmp_path / "ws", disk_cache=False, models=models))
    try:
        if listed:
            assert set(models) <= {e.name for e in engine.list_models()}
        inst = int(np.unique(frame.instances[frame.instances > 0])[0])
        ys, xs = np.nonzero(frame.instances == inst)
        got = engine.segment(frame, Prompt(points=np.array([[xs[0], ys[0]]]), labels=np.ones(1, np.int64)),
                             models=list(models))
        assert set(got) == set(models)
        assert all(g.masks.shape[1:] == frame.rgb.shape[:2] and np.isfinite(g.scores).all() for g in got.values())
    finally:
        engine.close()


# ---- reference packages imported with stand-ins ---------------------------------------------------------------
@contextlib.contextmanager
def stand_in_modules(modules: dict[str, Any]) -> Iterator[None]:
    """Put `modules` (name -> module) into sys.modules for the block (a reference package's imports that cannot be
    installed here, e.g. torchvision or timm), then restore what was there before, or remove them."""
    saved = {k: sys.modules.get(k) for k in modules}
    sys.modules.update(modules)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v


def block_output_shapes(blocks: Any, image_size: int = 256) -> list[tuple[int, ...]]:
    """The per-sample output shape of each encoder block (forward hooks) when its encoder runs on one random
    float[1, 3, image_size, image_size] image; `blocks`: (encoder, its list of blocks)."""
    import torch

    enc, mods = blocks
    seen: dict[int, tuple[int, ...]] = {}
    hooks = [b.register_forward_hook(lambda m, a, o, i=i: seen.__setitem__(i, tuple(o.shape[1:])))
             for i, b in enumerate(mods)]
    try:
        with torch.no_grad():
            enc(torch.randn(1, 3, image_size, image_size))
    finally:
        for h in hooks:
            h.remove()
    return [seen[i] for i in range(len(mods))]


# ---- waiting --------------------------------------------------------------------------------------------------
def wait_until(predicate: Callable[[], Any], *, timeout: float = 20.0, interval: float = 0.05,
               what: str = "condition") -> Any:
    """Poll `predicate` until it returns something truthy (returned); AssertionError after `timeout` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(interval)


# ---- the studio's cloud ---------------------------------------------------------------------------------------
def world(p_cam) -> np.ndarray:
    """A point of the depth camera's frame (OpenCV axes, metres) in the studio's world frame, float64[3]."""
    from repsam_ui import picking
    from repsam_ui.scene_panel import CAMERA_WXYZ

    return picking.quat_to_matrix(CAMERA_WXYZ) @ np.asarray(p_cam, np.float64)


def object_point(ui) -> tuple[int, tuple[int, int]]:
    """Index of a cloud point on a ground-truth object (the middle one of all on-object points), and its pixel."""
    st = ui.state
    px = st.cloud.pixels
    on = st.frame.instances[px[:, 1], px[:, 0]] > 0
    i = int(np.flatnonzero(on)[len(np.flatnonzero(on)) // 2])
    return i, tuple(int(v) for v in px[i])


def largest_object_point(ui) -> tuple[int, int]:
    """Index of the cloud point nearest the pixel centre of the largest ground-truth object, and that object's id."""
    st = ui.state
    px = st.cloud.pixels
    ids = st.frame.instances[px[:, 1], px[:, 0]]
    obj = np.bincount(ids[ids > 0]).argmax()
    sel = np.flatnonzero(ids == obj)
    centre = px[sel].mean(axis=0)
    i = sel[np.argmin(np.linalg.norm(px[sel] - centre, axis=1))]
    return int(i), int(obj)


JOB_START_MODES: dict[str, dict[str, Any]] = {
    "cold": {},
    # the diagnostic sleep kind started as a warm kind would be (forked from the worker's forkserver), with a
    # forkserver that imports only the sleep kind (the real one imports torch: backend.jobs.warm.WARM_MODULES)
    # (warmed up before the worker serves, so that the first job forks too)
    "warm": {"warm_kinds": ("sleep",), "warm_modules": ("backend.jobs.sleep",), "warm_up_first": True},
}
"""start_worker options of the two ways a job's process starts (backend.jobs.warm)."""

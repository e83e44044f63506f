"""Generate a synthetic dataset of one domain on disk, deterministically, optionally with worker processes.

Work is cut into units (one scene and its `frames_per_scene` frames); unit u draws all of its randomness from
`numpy.random.default_rng([seed, crc32(domain), u])`, so the files do not depend on the number of workers.
The dataset is written into a temporary sibling folder and renamed into place when complete.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import zlib
from concurrent.futures import ProcessPoolExecutor
from functools import lru_cache
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from backend.data.frame import RGBDFrame
from backend.data.synthetic.domains import ALL_DOMAINS, DomainConfig, domain_config
from backend.data.synthetic.objects import CLASS_IDS
from backend.data.synthetic.sensor import camera_model
from backend.data.synthetic.writers import WRITERS, BopWriter
from backend.errors import ConfigError, DatasetError

__all__ = ["GENERATOR", "GENERATOR_VERSION", "DEMO_FRAMES", "generate", "ensure_demo", "is_complete", "render_unit"]

GENERATOR = "backend.data.synthetic"
GENERATOR_VERSION = "1.2.0"  # bump whenever output for a given seed changes
DEMO_FRAMES = 4


def _unit_rng(seed: int, domain: str, unit: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), zlib.crc32(domain.encode()), int(unit)])


@lru_cache(maxsize=4)
def _library(cfg_json: str, seed: int):
    from backend.data.synthetic.builder import model_library

    cfg = DomainConfig.from_json(cfg_json)
    return model_library(cfg, seed) if cfg.model_library else None


def _writer(layout: str, root: Path, cfg_json: str | None, seed: int):
    if layout == "bop":
        return BopWriter(root, _library(cfg_json, seed))
    return WRITERS[layout](root)


def render_unit(domain: str, unit: int, count: int, *, seed: int, width: int = 640, height: int = 480,
                config: DomainConfig | None = None) -> tuple[list[RGBDFrame], dict[str, Any]]:
    """Render the frames of one unit (one scene) of a domain, without writing anything.

    Returns:
        (`count` frames, the scene description: support kind, objects, lights).
    """
    rng = _unit_rng(seed, domain, unit)
    if domain == "natural":
        from backend.data.synthetic.natural import render_natural  # written separately; imported lazily

        frames = []
        for _ in range(count):
            frame = render_natural(rng, width=width, height=height)
            frame.meta.update(domain=domain)
            frames.append(frame)
        return frames, {"support": "none"}

    from backend.data.synthetic.builder import build_scene, camera_path
    from backend.data.synthetic.render import SceneRaycaster, render

    cfg = config or domain_config(domain)
    library = _library(cfg.to_json(), seed)
    scene = build_scene(cfg, rng, library=library)
    cams = camera_path(cfg, scene, rng, count, width=width, height=height)
    frames, rc, shown = [], None, -1
    for j, cam in enumerate(cams):
        n_obj = len(scene.objects)
        if cfg.incremental and scene.objects:
            n_obj = max(1, math.ceil(len(scene.objects) * (j + 1) / cfg.frames_per_scene))
        if rc is None or n_obj != shown:
            rc = SceneRaycaster(scene.subset(n_obj))
            shown = n_obj
        frame = render(rc.scene, cam, cfg.sensor, rng, raycaster=rc, full_masks=cfg.layout == "bop")
        frame.meta.update(domain=domain, support=scene.support_kind)
        frames.append(frame)
    return frames, scene.describe()


def _render_unit(domain: str, cfg_json: str | None, unit: int, first: int, count: int, seed: int,
                 width: int, height: int, root: str) -> dict[str, Any]:
    """Render and write one unit; runs in the main process or in a worker (arguments are plain data)."""
    cfg = DomainConfig.from_json(cfg_json) if cfg_json else None
    frames, info = render_unit(domain, unit, count, seed=seed, width=width, height=height, config=cfg)
    layout = "repsam" if cfg is None else cfg.layout
    return _writer(layout, Path(root), cfg_json, seed).write_unit(unit, frames, first, info)


def is_complete(root: str | Path, *, domain: str | None = None, n: int | None = None, seed: int | None = None,
                width: int | None = None, height: int | None = None) -> bool:
    """Whether `root` holds a finished dataset of this generator version (and domain / size / seed if given)."""
    path = Path(root) / "metadata.json"
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    return (meta.get("generator") == GENERATOR and meta.get("generator_version") == GENERATOR_VERSION
            and (domain is None or meta.get("domain") == domain) and (n is None or meta.get("n_frames") == n)
            and (seed is None or meta.get("seed") == seed) and (width is None or meta.get("width") == width)
            and (height is None or meta.get("height") == height))


def _check_args(domain: str, n: int, width: int, height: int, workers: int) -> None:
    if domain not in ALL_DOMAINS:
        raise ConfigError(f"unknown domain {domain!r}: choose one of {', '.join(ALL_DOMAINS)} (or 'all' on the CLI)")
    if int(n) != n or n < 1:
        raise ConfigError(f"n must be a positive number of frames, got {n!r}")
    for name, v in (("width", width), ("height", height)):
        if int(v) != v or not 16 <= v <= 4096:
            raise ConfigError(f"{name} must be an integer number of pixels in [16, 4096], got {v!r}")
    if int(workers) != workers or workers < 1:
        raise ConfigError(f"workers must be a positive integer, got {workers!r}")


def _metadata(domain: str, cfg: DomainConfig | None, n: int, seed: int, width: int, height: int, demo: bool) -> dict[str, Any]:
    meta: dict[str, Any] = {"generator": GENERATOR, "generator_version": GENERATOR_VERSION, "domain": domain,
                            "seed": int(seed), "n_frames": int(n), "width": int(width), "height": int(height),
                            "demo": bool(demo), "depth_unit": "mm"}
    if cfg is None:
        from backend.data.synthetic import natural

        meta["params"] = {"renderer": "backend.data.synthetic.natural.render_natural"}
        classes = getattr(natural, "CLASSES", None) or getattr(natural, "SHAPE_FAMILIES", None)
        if isinstance(classes, dict):
            meta["classes"] = {str(k): str(v) for k, v in classes.items()}
        elif classes is not None:
            meta["classes"] = {str(i + 1): str(c) for i, c in enumerate(classes)}
        return meta
    model = camera_model(cfg.camera)
    meta.update(params=cfg.to_dict(), camera={"model": model.name, "description": model.description},
                intrinsics=model.intrinsics(width, height).to_dict(),
                classes={str(v): k for k, v in CLASS_IDS.items()})
    return meta


def generate(domain: str, n: int, out: str | Path, *, seed: int, width: int = 640, height: int = 480,
             workers: int = 1, overwrite: bool = False, progress: bool = False, demo: bool = False,
             config: DomainConfig | None = None, splits: tuple[float, float, float] = (0.8, 0.1, 0.1)) -> Path:
    """Render `n` frames of a synthetic domain and write them as a dataset that `open_dataset(out)` reads.

    Args:
        domain: `tabletop`, `transparent`, `clutter`, `bin`, `sequence`, `textureless` or `natural`.
        n: number of frames.
        out: dataset folder to create (layout per domain: ocid for tabletop, bop for textureless, else repsam).
        seed: base seed; the same (domain, n, seed, size, generator version) gives identical files.
        width, height: image size in pixels (camera intrinsics are rescaled from each sensor's reference).
        workers: worker processes (results do not depend on it).
        overwrite: replace `out` if it already holds a dataset made by this generator.
        progress: show a tqdm progress bar.
        demo: mark the dataset as the studio's demo set in metadata.json.
        config: a custom `DomainConfig` instead of the domain's preset (robotic domains only).
        splits: train / val / test shares of the `repsam` layout's splits.json (whole scenes per split); the
            OCID and BOP layouts keep their published split rules.

    Returns:
        The dataset root `out`.
    """
    _check_args(domain, n, width, height, workers)
    if len(splits) != 3 or min(splits) < 0 or abs(sum(splits) - 1) > 1e-6:
        raise DatasetError(f"splits must be three shares (train, val, test) summing to 1, got {splits}")
    out = Path(out).expanduser()
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise DatasetError(f"{out} already exists and is not empty: choose another output folder or pass "
                               "overwrite=True (--overwrite)")
        if not (out / "metadata.json").is_file() or json.loads((out / "metadata.json").read_text()).get("generator") != GENERATOR:
            raise DatasetError(f"{out} is not empty and was not written by {GENERATOR}: refusing to overwrite it")
    cfg = None if domain == "natural" else (config or domain_config(domain))
    cfg_json = cfg.to_json() if cfg else None
    if cfg is not None and cfg.layout != "repsam" and tuple(splits) != (0.8, 0.1, 0.1):
        raise DatasetError(f"splits= applies to the repsam layout; {domain} is written as {cfg.layout}, whose "
                           "split rules are that format's own (OCID and BOP: 70/15/15 by sequence or scene): "
                           "drop --splits, or render more frames for a larger test split")
    per = 1 if cfg is None else cfg.frames_per_scene
    units = [(u, u * per, min(per, n - u * per)) for u in range(math.ceil(n / per))]
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.partial-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    args = [(domain, cfg_json, u, first, count, seed, width, height, str(tmp)) for u, first, count in units]
    from tqdm import tqdm

    bar = tqdm(total=n, desc=f"{domain:>11}", unit="frame", disable=not progress, leave=True)
    records: list[dict[str, Any]] = []
    try:
        if workers == 1 or len(units) == 1:
            for a in args:
                records.append(_render_unit(*a))
                bar.update(a[4])
        else:
            with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
                futures = [pool.submit(_render_unit, *a) for a in args]
                for a, fut in zip(args, futures):
                    records.append(fut.result())
                    bar.update(a[4])
        layout = "repsam" if cfg is None else cfg.layout
        meta = _metadata(domain, cfg, n, seed, width, height, demo)
        writer = _writer(layout, tmp, cfg_json, seed)
        if layout == "repsam":
            meta["splits"] = list(splits)
            writer.finalize(records, meta, fractions=tuple(splits))
        else:
            writer.finalize(records, meta)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        bar.close()
    if out.exists():
        old = out.parent / f".{out.name}.old-{os.getpid()}"
        out.rename(old)
        tmp.rename(out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        tmp.rename(out)
    return out


def ensure_demo(root: str | Path = "datasets/demo", *, frames: int = DEMO_FRAMES, width: int = 640,
                height: int = 480, workers: int = 1, progress: bool = False) -> Path:
    """The studio's small demo set: `frames` frames of each of the 7 domains in `<root>/<domain>`.

    Domains already complete for this generator version are reused; missing or stale ones are regenerated.
    Returns `root`.
    """
    root = Path(root).expanduser()
    for domain in ALL_DOMAINS:
        target = root / domain
        if is_complete(target, domain=domain, n=frames, seed=0, width=width, height=height):
            continue
        generate(domain, frames, target, seed=0, width=width, height=height, workers=workers, overwrite=True,
                 progress=progress, demo=True)
    return root

"""Collect per-block activations of a frozen SAM image encoder with forward hooks and stream them into CKA moments.

Two measures (DESIGN.md, "The method, made precise"):
- domain: source images and target images through ONE model; per block the unpaired domain CKA of the two token
  covariances, plus the mean-shift term.
- paired: the SAME images through TWO models (e.g. frozen vs adapted); per block the linear CKA of their tokens.

Seeds draw image subsets; every image needed by any seed goes through the model once and its moments are added
to each seed's accumulators with a weight, so memory is O(seeds · blocks · width²), flat in the image count.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from backend.analysis.cka import CovarianceAccumulator, PairedAccumulator, domain_cka_from, mean_shift_from
from backend.analysis.report import (MEAN_SHIFT_DEFINITION, LayerSimilarity, LayerSimilarityReport,
                                     definition)
from backend.errors import ConfigError, DatasetError, ModelError
from backend.models.preprocess import prepare_image

__all__ = ["PROJECT_SEEDS", "AnalysisConfig", "seeds_for", "find_vision_encoder", "model_label", "resolve_images",
           "draw_subsets", "domain_layer_similarity", "paired_layer_similarity", "analyze_layers"]

PROJECT_SEEDS = (42, 123, 456, 789, 1024)  # DESIGN.md's five seeds
Progress = Callable[[int, int], None]
_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")


def seeds_for(count: int) -> tuple[int, ...]:
    """The first `count` seeds: the project's five, then 2000, 2001, ..."""
    if count < 1:
        raise ConfigError(f"seeds must be >= 1, got {count}")
    return tuple(PROJECT_SEEDS[:count]) + tuple(2000 + i for i in range(max(0, count - len(PROJECT_SEEDS))))


@dataclass(frozen=True)
class AnalysisConfig:
    """Options of one layer-wise analysis (runtime settings such as the device are kept apart).

    Args:
        measure: "domain" (unpaired source vs target, one model) or "paired" (two models, same images).
        n_images: images per seed subset and domain (capped at the dataset's size).
        seeds: seeds of the image subsets; the std over them is the reported std.
        tokens_per_image: tokens kept per image and block, drawn at random once per image (None = all).
        batch_size: images per forward pass.
        debiased: paired measure only: the U-statistic (debiased) HSIC instead of the biased one.
        token_seed: seed of the token subsampling.
    """

    measure: str = "domain"  # which of DESIGN.md's two measures
    n_images: int = 40  # the paper's Table 1 used 500; 40 keeps a CPU run in minutes
    seeds: tuple[int, ...] = PROJECT_SEEDS  # mean ± std over image subsets, as in Table 1
    tokens_per_image: int | None = None  # subsampling bounds the accumulate cost on large grids
    batch_size: int = 8  # a forward pass batch that fits a laptop
    debiased: bool = False  # biased CKA is the standard; debiased removes the finite-n bias
    token_seed: int = 0  # fixes which tokens are kept

    def __post_init__(self) -> None:
        if self.measure not in ("domain", "paired"):
            raise ConfigError(f"AnalysisConfig.measure must be 'domain' or 'paired', got {self.measure!r}")
        if self.n_images < 2:
            raise ConfigError(f"AnalysisConfig.n_images must be >= 2, got {self.n_images}")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ConfigError(f"AnalysisConfig.seeds must be non-empty and distinct, got {self.seeds}")
        object.__setattr__(self, "seeds", tuple(int(s) for s in self.seeds))
        if self.tokens_per_image is not None and self.tokens_per_image < 1:
            raise ConfigError(f"AnalysisConfig.tokens_per_image must be >= 1 or None, got {self.tokens_per_image}")
        if self.batch_size < 1:
            raise ConfigError(f"AnalysisConfig.batch_size must be >= 1, got {self.batch_size}")
        if self.debiased and self.measure != "paired":
            raise ConfigError("AnalysisConfig.debiased applies to the paired measure only")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["seeds"] = list(self.seeds)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "AnalysisConfig":
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ConfigError(f"unknown AnalysisConfig fields {sorted(unknown)}")
        return cls(**{**d, "seeds": tuple(d.get("seeds", PROJECT_SEEDS))})


# -- models ---------------------------------------------------------------------------------------------------
def find_vision_encoder(model: Any) -> nn.Module:
    """The SAM image encoder (with `.layers`) of a SamModel, a PEFT-wrapped one, or an object with `.model`."""
    seen = 0
    while seen < 4 and model is not None:
        enc = getattr(model, "vision_encoder", None)
        if isinstance(enc, nn.Module) and hasattr(enc, "layers"):
            return enc
        if isinstance(model, nn.Module):
            for name, mod in model.named_modules():
                if name.endswith("vision_encoder") and hasattr(mod, "layers"):
                    return mod
        nxt = getattr(model, "model", None)
        model, seen = (nxt if nxt is not None else getattr(model, "base", None)), seen + 1
    raise ModelError("expected a SAM model (transformers SamModel, a PEFT model around one, a LoadedModel, or an "
                     "object with a `.model` SamModel); load one with backend.models.loading.load_model")


def model_label(model: Any) -> str:
    """Registry name of a model, prefixed `random:` unless it carries pretrained weights."""
    info = getattr(model, "info", None)  # a backend.models.handle.LoadedModel knows what it is
    if info is not None and hasattr(info, "kind"):
        return info.name if info.kind != "random" else f"random:{info.name}"
    base = model
    for _ in range(4):
        if hasattr(base, "repsam_spec") or not hasattr(base, "model"):
            break
        base = base.model
    spec = getattr(base, "repsam_spec", None)
    if spec is None:
        for m in (base.modules() if isinstance(base, nn.Module) else ()):
            spec = getattr(m, "repsam_spec", None)
            if spec is not None:
                base = m
                break
    name = spec.name if spec is not None else type(base).__name__
    return name if getattr(base, "repsam_pretrained", False) else f"random:{name}"


def _blocks(encoder: nn.Module) -> list[nn.Module]:
    return list(encoder.layers)


# -- images ---------------------------------------------------------------------------------------------------
class _Rgb:
    __slots__ = ("rgb",)

    def __init__(self, rgb: np.ndarray) -> None:
        self.rgb = rgb


class _ImageFolder(Sequence):
    """A folder of RGB images (sorted by name) as a sequence of objects with `.rgb`."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.paths = sorted(p for p in root.iterdir() if p.suffix.lower() in _IMAGE_SUFFIXES)

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, i):  # type: ignore[override]
        from backend.data.imageio import read_rgb

        return _Rgb(read_rgb(self.paths[i]))


def resolve_images(data: Any) -> tuple[Sequence, str]:
    """A sequence of frames with `.rgb` and a label, from a dataset, any sequence of frames, or a path.

    Paths open with `backend.data.open_dataset`; a folder of plain RGB images is read as RGB-only frames.
    """
    if isinstance(data, (str, Path)):
        root = Path(data).expanduser()
        if not root.is_dir():
            raise DatasetError(f"dataset {root} does not exist or is not a directory: check the path")
        from backend.data import open_dataset

        try:
            return open_dataset(root), str(root)
        except DatasetError:
            folder = _ImageFolder(root)
            if len(folder) == 0:
                raise
            return folder, str(root)
    if not hasattr(data, "__getitem__") or not hasattr(data, "__len__"):
        raise DatasetError(f"expected a dataset path or an indexable sequence of frames with .rgb, got {type(data)}")
    return data, str(getattr(data, "root", type(data).__name__))


def draw_subsets(n_available: int, n_images: int, seeds: Sequence[int], *, stream: int = 0) -> list[np.ndarray]:
    """Per seed, a sorted subset of min(n_images, n_available) distinct indices of range(n_available)."""
    if n_available < 2:
        raise DatasetError(f"the analysis needs at least 2 images per dataset, found {n_available}")
    k = min(n_images, n_available)
    return [np.sort(np.random.default_rng([int(s), stream]).choice(n_available, size=k, replace=False))
            for s in seeds]


def _token_index(n_tokens: int, keep: int | None, *, seed: int, stream: int, image: int) -> torch.Tensor | None:
    if keep is None or keep >= n_tokens:
        return None
    rng = np.random.default_rng([seed, stream, image])
    return torch.from_numpy(np.sort(rng.choice(n_tokens, size=keep, replace=False)))


def _pixels(frames: Sequence, indices: Sequence[int], image_size: int) -> torch.Tensor:
    out = []
    for i in indices:
        rgb = getattr(frames[int(i)], "rgb", None)
        if rgb is None:
            raise DatasetError(f"item {i} of the dataset has no .rgb image")
        out.append(prepare_image(rgb, image_size)[0])
    return torch.stack(out)


class _Taps:
    """Forward hooks on every block; each call hands (block, tokens [B, t, p]) to `sink`."""

    def __init__(self, encoder: nn.Module, sink: Callable[[int, torch.Tensor], None]) -> None:
        self.sink = sink
        self.index: torch.Tensor | None = None  # [B, k] token indices of the current batch, or None = all
        self.handles = [b.register_forward_hook(self._hook(i)) for i, b in enumerate(_blocks(encoder))]

    def _hook(self, layer: int):
        def hook(module, args, output):
            h = output[0] if isinstance(output, (tuple, list)) else output
            tok = h.reshape(h.shape[0], -1, h.shape[-1])
            if self.index is not None:
                tok = torch.gather(tok, 1, self.index[:, :, None].to(tok.device).expand(-1, -1, tok.shape[-1]))
            self.sink(layer, tok)
        return hook

    def close(self) -> None:
        for h in self.handles:
            h.remove()


def _geometry(encoder: nn.Module) -> tuple[int, int, int, torch.device]:
    cfg = encoder.config
    grid = cfg.image_size // cfg.patch_size
    return cfg.image_size, grid * grid, cfg.hidden_size, next(encoder.parameters()).device


def _batches(order: np.ndarray, size: int):
    for i in range(0, len(order), size):
        yield order[i:i + size]


def _membership(subsets: list[np.ndarray], batch: np.ndarray) -> torch.Tensor:
    """[R, B] float64: 1 where seed r's subset contains image batch[b]."""
    return torch.tensor(np.stack([np.isin(batch, s) for s in subsets]).astype(np.float64))


def _run_domain(encoder, frames, subsets, cfg, stream, accs, progress, done, total):
    image_size, n_tok, _, device = _geometry(encoder)
    weights: dict[str, torch.Tensor] = {}
    taps = _Taps(encoder, lambda layer, tok: accs[layer].update(tok, weights=weights["w"]))
    try:
        for batch in _batches(np.unique(np.concatenate(subsets)), cfg.batch_size):
            weights["w"] = _membership(subsets, batch).to(device)
            idx = [_token_index(n_tok, cfg.tokens_per_image, seed=cfg.token_seed, stream=stream, image=int(i))
                   for i in batch]
            taps.index = None if idx[0] is None else torch.stack(idx)
            with torch.no_grad():
                encoder(_pixels(frames, batch, image_size).to(device))
            done += len(batch)
            if progress is not None:
                progress(done, total)
    finally:
        taps.close()
    return done


def _layers_report(values: np.ndarray, shifts: np.ndarray | None, n_images: int, n_tokens: int,
                   definition_: str) -> tuple[LayerSimilarity, ...]:
    out = []
    for layer in range(values.shape[0]):
        v = values[layer]
        sd = float(np.std(v, ddof=1)) if len(v) > 1 else 0.0
        ms = None if shifts is None else shifts[layer]
        out.append(LayerSimilarity(layer=layer, value=float(np.mean(v)), std=sd, n_images=n_images, n_tokens=n_tokens,
                                   definition=definition_, per_seed=tuple(float(x) for x in v),
                                   mean_shift=None if ms is None else float(np.mean(ms)),
                                   mean_shift_std=None if ms is None else
                                   (float(np.std(ms, ddof=1)) if len(ms) > 1 else 0.0)))
    return tuple(out)


def _notes(label: str, n_available: int, n_images: int, seeds: Sequence[int]) -> list[str]:
    if len(seeds) > 1 and n_available <= n_images:
        return [f"{label} has {n_available} images <= n_images={n_images}: every seed used all of them, so the "
                "std over seeds is 0 (token subsampling is fixed per image)"]
    return []


def domain_layer_similarity(model: Any, source: Any, target: Any, *, config: AnalysisConfig = AnalysisConfig(),
                            progress: Progress | None = None) -> LayerSimilarityReport:
    """Per-block domain CKA (and mean-shift term) between a source and a target image set, one frozen model.

    Args:
        model: a SamModel (or PEFT model / object with `.model`); it is run in inference mode, unchanged.
        source, target: datasets (indexable sequences of frames with `.rgb` uint8[H, W, 3]) or dataset paths.
        config: the analysis options (`measure` must be "domain").
        progress: called as progress(images_done, images_total) after each batch.
    """
    if config.measure != "domain":
        raise ConfigError("domain_layer_similarity needs AnalysisConfig(measure='domain')")
    t0 = time.perf_counter()
    encoder = find_vision_encoder(model)
    (src, src_label), (tgt, tgt_label) = resolve_images(source), resolve_images(target)
    _, n_tok, hidden, device = _geometry(encoder)
    n_layers, seeds = len(_blocks(encoder)), config.seeds
    sub_s = draw_subsets(len(src), config.n_images, seeds, stream=0)
    sub_t = draw_subsets(len(tgt), config.n_images, seeds, stream=1)
    total = len(np.unique(np.concatenate(sub_s))) + len(np.unique(np.concatenate(sub_t)))
    acc_s = [CovarianceAccumulator(hidden, replicates=len(seeds), device=device) for _ in range(n_layers)]
    acc_t = [CovarianceAccumulator(hidden, replicates=len(seeds), device=device) for _ in range(n_layers)]
    done = _run_domain(encoder, src, sub_s, config, 0, acc_s, progress, 0, total)
    _run_domain(encoder, tgt, sub_t, config, 1, acc_t, progress, done, total)
    rho = np.stack([domain_cka_from(a, b) for a, b in zip(acc_s, acc_t)])  # [L, R]
    shift = np.stack([mean_shift_from(a, b) for a, b in zip(acc_s, acc_t)])
    k = n_tok if config.tokens_per_image is None else min(n_tok, config.tokens_per_image)
    n_img = len(sub_s[0]) + len(sub_t[0])
    notes = _notes(f"source {src_label}", len(src), config.n_images, seeds) + \
        _notes(f"target {tgt_label}", len(tgt), config.n_images, seeds)
    return LayerSimilarityReport(
        model=model_label(model), source=src_label, target=tgt_label, measure="domain",
        definition=definition("domain"),
        layers=_layers_report(rho, shift, n_img, n_img * k, definition("domain")),
        n_images=n_img, tokens_per_image=config.tokens_per_image, seeds=seeds,
        seconds=time.perf_counter() - t0, mean_shift_definition=MEAN_SHIFT_DEFINITION, notes=tuple(notes),
        config={**config.to_dict(), "n_images_source": len(sub_s[0]), "n_images_target": len(sub_t[0]),
                "n_layers": n_layers, "hidden": hidden, "counts": "n_images/n_tokens: source + target per seed"})


def paired_layer_similarity(model_a: Any, model_b: Any, images: Any, *, config: AnalysisConfig = AnalysisConfig(
        measure="paired"), progress: Progress | None = None) -> LayerSimilarityReport:
    """Per-block paired linear CKA between two models (same architecture depth) on the same images.

    Args:
        model_a, model_b: SAM models (e.g. frozen vs adapted); both run in inference mode, unchanged.
        images: a dataset or path; each seed draws a subset of it.
        config: the analysis options (`measure` must be "paired"; `debiased` picks the U-statistic form).
        progress: called as progress(images_done, images_total) after each batch.
    """
    if config.measure != "paired":
        raise ConfigError("paired_layer_similarity needs AnalysisConfig(measure='paired')")
    t0 = time.perf_counter()
    enc_a, enc_b = find_vision_encoder(model_a), find_vision_encoder(model_b)
    frames, label = resolve_images(images)
    size_a, n_tok, p, device = _geometry(enc_a)
    size_b, n_tok_b, q, _ = _geometry(enc_b)
    n_layers = len(_blocks(enc_a))
    if len(_blocks(enc_b)) != n_layers or (size_a, n_tok) != (size_b, n_tok_b):
        raise ModelError("paired CKA needs two encoders with the same depth, input size and token grid; got "
                         f"{n_layers} vs {len(_blocks(enc_b))} blocks, {size_a} vs {size_b} px")
    seeds = config.seeds
    subsets = draw_subsets(len(frames), config.n_images, seeds, stream=0)
    order = np.unique(np.concatenate(subsets))
    accs = [PairedAccumulator(p, q, replicates=len(seeds), device=device) for _ in range(n_layers)]
    held: dict[int, torch.Tensor] = {}
    state: dict[str, torch.Tensor] = {}
    same = enc_a is enc_b  # one module seen twice: run it once and pair its tokens with themselves
    if same:
        taps_a = taps_b = _Taps(enc_a, lambda layer, tok: accs[layer].update(tok, tok, weights=state["w"]))
    else:
        taps_a = _Taps(enc_a, lambda layer, tok: held.__setitem__(layer, tok))
        taps_b = _Taps(enc_b, lambda layer, tok: accs[layer].update(held.pop(layer), tok, weights=state["w"]))
    try:
        for done, batch in enumerate(_batches(order, config.batch_size)):
            state["w"] = _membership(subsets, batch).to(device)
            idx = [_token_index(n_tok, config.tokens_per_image, seed=config.token_seed, stream=0, image=int(i))
                   for i in batch]
            taps_a.index = taps_b.index = None if idx[0] is None else torch.stack(idx)
            pix = _pixels(frames, batch, size_a)
            with torch.no_grad():
                enc_a(pix.to(device))
                if not same:
                    enc_b(pix.to(next(enc_b.parameters()).device))
            if progress is not None:
                progress(min(len(order), (done + 1) * config.batch_size), len(order))
    finally:
        taps_a.close()
        if not same:
            taps_b.close()
    values = np.stack([a.cka(debiased=config.debiased) for a in accs])
    k = n_tok if config.tokens_per_image is None else min(n_tok, config.tokens_per_image)
    d = definition("paired", debiased=config.debiased)
    n_img = len(subsets[0])
    return LayerSimilarityReport(
        model=model_label(model_a), source=label, target=model_label(model_b), measure="paired", definition=d,
        layers=_layers_report(values, None, n_img, n_img * k, d), n_images=n_img,
        tokens_per_image=config.tokens_per_image, seeds=seeds, seconds=time.perf_counter() - t0,
        notes=tuple(_notes(label, len(frames), config.n_images, seeds)),
        config={**config.to_dict(), "n_layers": n_layers, "model_b": model_label(model_b)})


def analyze_layers(model: Any, source: Any, target: Any = None, *, measure: str = "domain", other: Any = None,
                   n_images: int = 40, seeds: int | Sequence[int] = 5, tokens_per_image: int | None = None,
                   batch_size: int = 8, debiased: bool = False,
                   progress: Progress | None = None) -> LayerSimilarityReport:
    """The layer-wise analysis behind the studio and `python -m backend.analysis` (for `backend.api`).

    Args:
        model: a SamModel, or an object whose `.model` is one (it is not modified).
        source: the source dataset (natural images): a dataset, a sequence of frames with `.rgb`, or a path.
        target: the target dataset for measure="domain"; must be None for measure="paired".
        measure: "domain" (source vs target, one model) or "paired" (`model` vs `other` on the `source` images).
        other: the second model of the paired measure.
        n_images: images per seed subset and domain; seeds: how many seeds (the project's seeds first) or the seeds.
        tokens_per_image: tokens kept per image and block (None = all); batch_size: images per forward pass.
        debiased: paired only, the U-statistic CKA.
        progress: called as progress(images_done, images_total).

    Returns:
        The `LayerSimilarityReport` (save it with `.save(path)`).
    """
    seed_list = seeds_for(seeds) if isinstance(seeds, int) else tuple(seeds)
    cfg = AnalysisConfig(measure=measure, n_images=n_images, seeds=seed_list, tokens_per_image=tokens_per_image,
                         batch_size=batch_size, debiased=debiased)
    if measure == "domain":
        if target is None or other is not None:
            raise ConfigError("measure='domain' compares source and target images through one model: pass target=, "
                              "not other=")
        return domain_layer_similarity(model, source, target, config=cfg, progress=progress)
    if other is None or target is not None:
        raise ConfigError("measure='paired' compares two models on the same images: pass other=<second model> and "
                          "the images as source, with target=None")
    return paired_layer_similarity(model, other, source, config=cfg, progress=progress)

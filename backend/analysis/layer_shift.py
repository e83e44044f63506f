"""Collect per-block activations of a frozen SAM image encoder with forward hooks and stream them into CKA moments.

Two measures (docs/design.md, "The method, made precise"):
- domain: source images and target images through ONE model; per block the unpaired domain CKA of the two token
  covariances, plus the mean-shift term.
- paired: the SAME images through TWO models (e.g. frozen vs adapted); per block the linear CKA of their tokens.

Seeds draw image subsets; every image needed by any seed goes through the model once and its moments are added
to each seed's accumulators with a weight, so memory is O(seeds · blocks · width²), flat in the image count.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from backend.analysis.cka import CovarianceAccumulator, PairedAccumulator, domain_cka_from, mean_shift_from
from backend.analysis.config import PROJECT_SEEDS, AnalysisConfig
from backend.analysis.floor import shift_test
from backend.analysis.images import draw_domain_subsets, draw_subsets, resolve_images, size_warnings
from backend.analysis.report import (MEAN_SHIFT_DEFINITION, LayerSimilarity, LayerSimilarityReport,
                                     definition)
from backend.analysis.taps import (Taps, batches, block_shapes, blocks, encoder_geometry, encoder_id,
                                   find_vision_encoder, is_hiera, is_staged, membership, model_label, pixels,
                                   select_tokens, token_batch)
from backend.errors import ConfigError, ModelError
from backend.models.preprocess import geometry

__all__ = ["PROJECT_SEEDS", "AnalysisConfig", "seeds_for", "find_vision_encoder", "model_label", "resolve_images",
           "draw_subsets", "domain_layer_similarity", "paired_layer_similarity", "analyze_layers"]

Progress = Callable[[int, int], None]


def seeds_for(count: int) -> tuple[int, ...]:
    """The first `count` seeds: the project's five, then 2000, 2001, ..."""
    if count < 1:
        raise ConfigError(f"seeds must be >= 1, got {count}")
    return tuple(PROJECT_SEEDS[:count]) + tuple(2000 + i for i in range(max(0, count - len(PROJECT_SEEDS))))


def _run(encoders: Sequence[nn.Module], frames: Sequence, order: np.ndarray, cfg: AnalysisConfig, stream: int,
         on_batch: Callable[[np.ndarray], None], sizes: set[tuple[int, int]], progress: Progress | None, done: int,
         total: int) -> int:
    """Run `frames[order]` through each encoder in batches, the taps' token selection set per batch."""
    image_size, patch, n_tok, _, device = encoder_geometry(encoders[0])
    grids = sorted({s.grid for s in block_shapes(encoders[0])})
    for batch in batches(order, cfg.batch_size):
        pix, geos = pixels(frames, batch, image_size, square=is_hiera(encoders[0]))
        sizes.update(g.orig_hw for g in geos)
        sel = {grid: token_batch([select_tokens(g, image_size // grid, tokens=cfg.tokens, keep=cfg.tokens_per_image,
                                                seed=cfg.token_seed, stream=stream, image=int(i))
                                  for g, i in zip(geos, batch)], grid * grid) for grid in grids}
        on_batch(batch, sel if len(grids) > 1 else sel[grids[0]])
        with torch.no_grad():
            for enc in encoders:
                enc(pix.to(next(enc.parameters()).device))
        done += len(batch)
        if progress is not None:
            progress(done, total)
    return done


def _spread(v: np.ndarray) -> float:
    return float(np.std(v, ddof=1)) if len(v) > 1 else 0.0


def _layers_report(values: np.ndarray, shifts: np.ndarray | None, n_images: int, n_tokens: int | Sequence[int],
                   definition_: str, floor: np.ndarray | None = None,
                   alpha: float = 0.05) -> tuple[tuple[LayerSimilarity, ...], str | None]:
    """Per-block results from values [L, R] (and mean shifts, floors [L, R]); with the floor test's description.
    `n_tokens`: one count for every block, or one per block (Hiera's grids differ by stage)."""
    test = None if floor is None else shift_test(values, floor, alpha=alpha)
    out = []
    for layer in range(values.shape[0]):
        v = values[layer]
        extra: dict[str, Any] = {}
        if shifts is not None:
            extra.update(mean_shift=float(np.mean(shifts[layer])), mean_shift_std=_spread(shifts[layer]))
        if test is not None:
            extra.update(floor=float(np.mean(floor[layer])), floor_std=_spread(floor[layer]),
                         floor_per_seed=tuple(float(x) for x in floor[layer]), shift=test.shift[layer],
                         shift_std=test.shift_std[layer], shift_p=test.p_value[layer],
                         shift_p_holm=test.p_holm[layer], shifted=test.shifted[layer])
        k = n_tokens if isinstance(n_tokens, int) else int(n_tokens[layer])
        out.append(LayerSimilarity(layer=layer, value=float(np.mean(v)), std=_spread(v), n_images=n_images,
                                   n_tokens=k, definition=definition_, per_seed=tuple(float(x) for x in v),
                                   **extra))
    return tuple(out), None if test is None else test.description


def _token_count(sizes: int, n_tok: int, cfg: AnalysisConfig, valid: int) -> int:
    k = valid if cfg.tokens == "valid" else n_tok
    return sizes * (k if cfg.tokens_per_image is None else min(k, cfg.tokens_per_image))


def _valid_tokens(frames: Sequence, encoder: nn.Module) -> int:
    """Valid tokens of the first frame (the count a report states; frames of other sizes may differ)."""
    image_size, patch, _, _, _ = encoder_geometry(encoder)
    rgb = frames[0].rgb
    return len(select_tokens(geometry(rgb.shape[:2], image_size, square=is_hiera(encoder)), patch, tokens="valid",
                             keep=None, seed=0, stream=0, image=0))


def _block_tokens(n_images: int, frames: Sequence, encoder: nn.Module, cfg: AnalysisConfig) -> int | list[int]:
    """Tokens per seed of every block: one count for a plain ViT, one per block for a staged encoder (each on its
    own grid; under SAM 2's square resize every token is valid, under a TinyViT's padded resize not)."""
    image_size, _, n_tok, _, _ = encoder_geometry(encoder)
    if not is_staged(encoder):
        return _token_count(n_images, n_tok, cfg, _valid_tokens(frames, encoder))
    geo = geometry(frames[0].rgb.shape[:2], image_size, square=is_hiera(encoder))
    return [_token_count(n_images, s.grid ** 2, cfg, len(select_tokens(geo, image_size // s.grid, tokens="valid",
                                                                        keep=None, seed=0, stream=0, image=0)))
            for s in block_shapes(encoder)]


def _stage_config(encoder: nn.Module) -> dict[str, Any]:
    """The report's record of the blocks' shapes: widths, grids and stages (plots group blocks by stage)."""
    shapes = block_shapes(encoder)
    return {"block_widths": [s.width for s in shapes], "block_grids": [s.grid for s in shapes],
            "block_stages": [s.stage for s in shapes]}


def domain_layer_similarity(model: Any, source: Any, target: Any, *, config: AnalysisConfig = AnalysisConfig(),
                            progress: Progress | None = None,
                            source_cache: dict | None = None) -> LayerSimilarityReport:
    """Per-block domain CKA (and mean-shift term) between a source and a target image set, one frozen model,
    with the same-domain floor and which blocks are shifted beyond it (`config.floor`).

    Per seed the source gives two disjoint parts A and B and the target T, all of n images
    (`images.draw_domain_subsets`); rho = CKA(A, T), floor = CKA(A, B). Every image is run through the model once.

    Args:
        model: a SamModel (or PEFT model / object with `.model`); it is run in inference mode, unchanged.
        source, target: datasets (indexable sequences of frames with `.rgb` uint8[H, W, 3]) or dataset paths.
        config: the analysis options (`measure` must be "domain").
        progress: called as progress(images_done, images_total) after each batch.
        source_cache: a dict kept across calls with one source and several targets: the source's moments are
            computed once per (encoder, subsets, token settings) and reused (the results are identical).
    """
    if config.measure != "domain":
        raise ConfigError("domain_layer_similarity needs AnalysisConfig(measure='domain')")
    t0 = time.perf_counter()
    encoder = find_vision_encoder(model)
    (src, src_label), (tgt, tgt_label) = resolve_images(source), resolve_images(target)
    _, _, n_tok, hidden, device = encoder_geometry(encoder)
    n_layers, seeds, r = len(blocks(encoder)), config.seeds, len(config.seeds)
    notes: list[str] = []
    if config.floor:
        subs = draw_domain_subsets(len(src), len(tgt), config.n_images, seeds)
        sub_a, sub_b, sub_t, n = subs.a, subs.b, subs.t, subs.size
        if n < config.n_images:
            notes.append(f"{n} images per subset, not n_images={config.n_images}: the floor needs two disjoint source "
                         f"parts of the target's size (source has {len(src)}, target {len(tgt)} images)")
        if r > 1 and not subs.independent:
            notes.append(f"the {r} seeds' subsets share images (source {len(src)} < {2 * n * r} or target "
                         f"{len(tgt)} < {n * r} images), so the spread over seeds understates the sampling noise "
                         "and the shift test is optimistic: give more images for independent seeds")
        src_sets = sub_a + sub_b
    else:
        sub_a, sub_t = draw_subsets(len(src), config.n_images, seeds, stream=0), \
            draw_subsets(len(tgt), config.n_images, seeds, stream=1)
        n, src_sets = len(sub_a[0]), sub_a
        notes += _notes(f"source {src_label}", len(src), config.n_images, seeds) + \
            _notes(f"target {tgt_label}", len(tgt), config.n_images, seeds)
    order_s, order_t = np.unique(np.concatenate(src_sets)), np.unique(np.concatenate(sub_t))
    key = (str(source) if isinstance(source, (str, Path)) else id(source), len(src), encoder_id(encoder), config.tokens, config.tokens_per_image, config.token_seed,
           tuple(tuple(int(i) for i in x) for x in src_sets))
    cached = None if source_cache is None else source_cache.get(key)
    total = len(order_t) + (0 if cached else len(order_s))
    widths = [b.width for b in block_shapes(encoder)]
    acc_t = [CovarianceAccumulator(w, replicates=r, device=device) for w in widths]
    sizes_t: set[tuple[int, int]] = set()
    if cached is None:
        acc_s = [CovarianceAccumulator(w, replicates=len(src_sets), device=device) for w in widths]
        sizes_s: set[tuple[int, int]] = set()
        passes = [(acc_s, src, src_sets, order_s, 0, sizes_s, 0), (acc_t, tgt, sub_t, order_t, 1, sizes_t, len(order_s))]
    else:  # the same source subsets through the same encoder: reuse their moments (several targets, one source)
        acc_s, sizes_s = cached
        passes = [(acc_t, tgt, sub_t, order_t, 1, sizes_t, 0)]
    for accs, frames, sets, order, stream, sizes, done in passes:
        state: dict[str, Any] = {}
        taps = Taps(encoder, lambda layer, tok, mask, accs=accs, state=state:
                    accs[layer].update(tok, weights=state["w"], mask=mask))

        def on_batch(batch, sel, taps=taps, state=state, sets=sets):
            state["w"] = membership(sets, batch).to(device)
            taps.tokens = sel
        try:
            _run([encoder], frames, order, config, stream, on_batch, sizes, progress, done, total)
        finally:
            taps.close()
    if source_cache is not None:
        source_cache[key] = (acc_s, sizes_s)
    part_a = [a.replicas(slice(0, r)) for a in acc_s]
    rho = np.stack([domain_cka_from(a, b) for a, b in zip(part_a, acc_t)])  # [L, R]
    shift = np.stack([mean_shift_from(a, b) for a, b in zip(part_a, acc_t)])
    floor = None
    if config.floor:
        floor = np.stack([domain_cka_from(a, s.replicas(slice(r, 2 * r))) for a, s in zip(part_a, acc_s)])
    layers, floor_test = _layers_report(rho, shift, 2 * n, _block_tokens(2 * n, tgt, encoder, config),
                                        definition("domain"), floor, config.alpha)
    warnings = size_warnings(sizes_s, sizes_t, source=src_label, target=tgt_label)
    return LayerSimilarityReport(
        model=model_label(model), source=src_label, target=tgt_label, measure="domain",
        definition=definition("domain"), layers=layers, n_images=2 * n, tokens_per_image=config.tokens_per_image,
        seeds=seeds, seconds=time.perf_counter() - t0, mean_shift_definition=MEAN_SHIFT_DEFINITION,
        notes=tuple(notes), tokens=config.tokens, floor_test=floor_test, warnings=tuple(warnings),
        image_sizes={"source": sorted([list(x) for x in sizes_s]), "target": sorted([list(x) for x in sizes_t])},
        config={**config.to_dict(), "n_images_source": n, "n_images_target": n, "n_layers": n_layers,
                "hidden": hidden, "counts": "n_images/n_tokens: source + target per seed",
                "floor_images": f"{n} source images disjoint from the comparison's" if config.floor else None,
                "independent_seeds": bool(config.floor and subs.independent), **_stage_config(encoder)})


def _notes(label: str, n_available: int, n_images: int, seeds: Sequence[int]) -> list[str]:
    if len(seeds) > 1 and n_available <= n_images:
        return [f"{label} has {n_available} images <= n_images={n_images}: every seed used all of them, so the "
                "std over seeds is 0 (token subsampling is fixed per image)"]
    return []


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
    size_a, _, n_tok, p, device = encoder_geometry(enc_a)
    size_b, _, n_tok_b, q, _ = encoder_geometry(enc_b)
    n_layers = len(blocks(enc_a))
    grids_a, grids_b = [s.grid for s in block_shapes(enc_a)], [s.grid for s in block_shapes(enc_b)]
    if len(blocks(enc_b)) != n_layers or (size_a, n_tok) != (size_b, n_tok_b) or grids_a != grids_b:
        raise ModelError("paired CKA needs two encoders with the same depth, input size and token grids; got "
                         f"{n_layers} vs {len(blocks(enc_b))} blocks, {size_a} vs {size_b} px")
    seeds = config.seeds
    subsets = draw_subsets(len(frames), config.n_images, seeds, stream=0)
    order = np.unique(np.concatenate(subsets))
    accs = [PairedAccumulator(a.width, b.width, replicates=len(seeds), device=device)
            for a, b in zip(block_shapes(enc_a), block_shapes(enc_b))]
    held: dict[int, torch.Tensor] = {}
    state: dict[str, Any] = {}
    same = enc_a is enc_b  # one module seen twice: run it once and pair its tokens with themselves
    if same:
        taps = [Taps(enc_a, lambda layer, tok, mask: accs[layer].update(tok, tok, weights=state["w"], mask=mask))]
    else:
        taps = [Taps(enc_a, lambda layer, tok, mask: held.__setitem__(layer, tok)),
                Taps(enc_b, lambda layer, tok, mask: accs[layer].update(held.pop(layer), tok, weights=state["w"],
                                                                        mask=mask))]

    def on_batch(batch, sel):
        state["w"] = membership(subsets, batch).to(device)
        for t in taps:
            t.tokens = sel
    sizes: set[tuple[int, int]] = set()
    try:
        _run([enc_a] if same else [enc_a, enc_b], frames, order, config, 0, on_batch, sizes, progress, 0, len(order))
    finally:
        for t in taps:
            t.close()
    values = np.stack([a.cka(debiased=config.debiased) for a in accs])
    d = definition("paired", debiased=config.debiased)
    n_img = len(subsets[0])
    layers, _ = _layers_report(values, None, n_img, _block_tokens(n_img, frames, enc_a, config), d)
    return LayerSimilarityReport(
        model=model_label(model_a), source=label, target=model_label(model_b), measure="paired", definition=d,
        layers=layers, n_images=n_img, tokens_per_image=config.tokens_per_image, seeds=seeds,
        seconds=time.perf_counter() - t0, notes=tuple(_notes(label, len(frames), config.n_images, seeds)),
        tokens=config.tokens, image_sizes={"images": sorted([list(x) for x in sizes])},
        config={**config.to_dict(), "n_layers": n_layers, "model_b": model_label(model_b), **_stage_config(enc_a)})


def analyze_layers(model: Any, source: Any, target: Any = None, *, measure: str = "domain", other: Any = None,
                   n_images: int = 40, seeds: int | Sequence[int] = 5, tokens_per_image: int | None = None,
                   batch_size: int = 8, debiased: bool = False, tokens: str = "valid", floor: bool = True,
                   progress: Progress | None = None, source_cache: dict | None = None) -> LayerSimilarityReport:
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
        tokens: "valid" (drop tokens wholly in the resize padding) or "all".
        floor: domain only, also measure the same-domain floor and test which blocks are shifted beyond it.
        progress: called as progress(images_done, images_total).
        source_cache: domain only: a dict kept across calls of one source with several targets (see
            `domain_layer_similarity`).

    Returns:
        The `LayerSimilarityReport` (save it with `.save(path)`).
    """
    seed_list = seeds_for(seeds) if isinstance(seeds, int) else tuple(seeds)
    cfg = AnalysisConfig(measure=measure, n_images=n_images, seeds=seed_list, tokens_per_image=tokens_per_image,
                         batch_size=batch_size, debiased=debiased, tokens=tokens,
                         floor=floor and measure == "domain")
    if measure == "domain":
        if target is None or other is not None:
            raise ConfigError("measure='domain' compares source and target images through one model: pass target=, "
                              "not other=")
        return domain_layer_similarity(model, source, target, config=cfg, progress=progress,
                                       source_cache=source_cache)
    if other is None or target is not None:
        raise ConfigError("measure='paired' compares two models on the same images: pass other=<second model> and "
                          "the images as source, with target=None")
    return paired_layer_similarity(model, other, source, config=cfg, progress=progress)

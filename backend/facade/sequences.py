"""The sequence half of the `Engine` facade: the sequences of a dataset, and mask propagation through one with
any model of the catalogue, its per-object timeline and the user's corrections (a mixin of `backend.api.Engine`).

One `Track` per (dataset, sequence, model) lives in the engine, so a tab can propagate, look at the timeline,
jump to a flagged frame, correct it, accept and resume. Propagation runs on a private predictor of the model
(the loaded model's own lock serialises forward passes; the embedding cache is the engine's), so clicks in
other tabs are not held up for a whole sequence.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from backend.data import RGBDDataset
from backend.errors import DatasetError

if TYPE_CHECKING:  # imported where used: backend.sequences loads torch, and `backend.api` must not (app start)
    from backend.sequences import PropagationConfig, Track

__all__ = ["SequenceMixin"]


class _Frames:
    """The frames of one sequence, read lazily from the dataset (indexable, sized)."""

    def __init__(self, ds: RGBDDataset, indices: list[int]) -> None:
        self.ds, self.indices = ds, indices

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i: int):
        return self.ds[self.indices[i]]


class SequenceMixin:
    """Sequences and propagation of an `Engine` (state set up lazily here)."""

    def _seq_state(self) -> dict[str, Any]:
        with self._lock:
            if not hasattr(self, "_seq"):
                self._seq = {"sequences": {}, "tracks": {}}
            return self._seq

    def _ds(self, dataset: RGBDDataset | str | Path) -> RGBDDataset:
        return dataset if isinstance(dataset, RGBDDataset) else self.open_dataset(dataset)

    def sequences(self, dataset: RGBDDataset | str | Path) -> dict[str, list[int]]:
        """Sequence name -> dataset indices in recording order (cached). DatasetError when it has none.
        (Every method here takes a dataset or its path, as `Engine.frame` does.)"""
        dataset = self._ds(dataset)
        st = self._seq_state()
        key = str(dataset.root), dataset.split
        if key not in st["sequences"]:
            from backend.sequences.clips import dataset_sequences

            try:
                st["sequences"][key] = dataset_sequences(dataset)
            except DatasetError as e:  # remembered: asked again on every frame a studio tab opens
                st["sequences"][key] = e
        got = st["sequences"][key]
        if isinstance(got, DatasetError):
            raise DatasetError(str(got))
        return got

    def sequence_of(self, dataset: RGBDDataset | str | Path, index: int) -> tuple[str, list[int]]:
        """(sequence name, its dataset indices) of the frame at dataset index `index`."""
        dataset = self._ds(dataset)
        for name, idx in self.sequences(dataset).items():
            if int(index) in idx:
                return name, idx
        raise DatasetError(f"frame {index} of {dataset.root} is in no sequence: pick a frame of a recording")

    def track(self, dataset: RGBDDataset | str | Path, index: int, model: str) -> Track:
        """The `Track` of `model` on the sequence holding frame `index` (created empty the first time)."""
        dataset = self._ds(dataset)
        name, idx = self.sequence_of(dataset, index)
        key = (str(dataset.root), dataset.split, name, model)
        with self._lock:
            st = self._seq_state()
            if key not in st["tracks"]:
                from backend.sequences import Track

                st["tracks"][key] = Track(len(idx))
            return st["tracks"][key]

    def propagate(self, dataset: RGBDDataset | str | Path, index: int, *, model: str,
                  masks: Mapping[int, np.ndarray] | None = None, config: PropagationConfig | None = None,
                  should_stop: Callable[[], bool] | None = None,
                  on_frame: Callable[[int], None] | None = None, mode: str = "auto") -> Track:
        """Accept `masks` (object id -> bool[H, W]) at dataset frame `index`, then propagate every object
        accepted there through its sequence with `model`. Blocks until done: call it from a worker thread.

        `mode` (`backend.sequences.memory.PROPAGATION_MODES`): `auto` propagates a SAM 2 model (without a fine-tuned
        adapter) with SAM 2's own memory and every other model with the model-agnostic optical-flow propagator;
        `memory` / `flow` force one (`memory` on another model raises ModelError). The stop rule and the track's
        states are the same either way. Returns the sequence's `Track` (frame positions are positions in
        `sequence_of(...)[1]`); `on_frame` gets the dataset index of each frame as it is done.
        """
        dataset = self._ds(dataset)
        name, idx = self.sequence_of(dataset, index)
        tr = self.track(dataset, index, model)
        pos = idx.index(int(index))
        for k, m in (masks or {}).items():
            tr.accept(int(k), pos, m)
        shared, _ = self._predictor(model)
        from backend.models.predictor import SamPredictor
        from backend.sequences import PropagationConfig, propagate
        from backend.sequences.memory import propagation_mode

        cb = None if on_frame is None else (lambda j: on_frame(idx[j]))
        adapter = shared.adapter if isinstance(shared.adapter, str) else None
        if propagation_mode(shared.model, mode, adapter=adapter) == "memory":
            return self._memory_propagator(shared.model).propagate(
                _Frames(dataset, idx), tr, start=pos, config=config or PropagationConfig(), should_stop=should_stop,
                on_frame=cb)
        pred = SamPredictor(shared.model, adapter=shared.adapter, embedding_transform=shared.transform,
                            cache=shared.cache, refine=shared.refine, identity=shared.identity)
        try:
            return propagate(pred, _Frames(dataset, idx), tr, start=pos, config=config or PropagationConfig(),
                             should_stop=should_stop, on_frame=cb)
        finally:
            pred.close()

    def _memory_propagator(self, handle: Any):
        """SAM 2's memory propagator of the loaded model `handle` (its video model built once per model)."""
        from backend.models.sam2_video import memory_model
        from backend.sequences.memory import Sam2MemoryPropagator

        st = self._seq_state()
        with self._lock:
            have = st.setdefault("memory", {}).get(handle.model_id)
        if have is None:
            with handle.lock:
                have = Sam2MemoryPropagator(memory_model(handle))
            with self._lock:
                have = st["memory"].setdefault(handle.model_id, have)
        return have

    def accept_frame(self, dataset: RGBDDataset | str | Path, index: int, *, model: str,
                     masks: Mapping[int, np.ndarray] | None = None) -> list[int]:
        """The user's word on frame `index`: `masks` (object id -> bool[H, W], a correction) replace those
        objects' masks, and every other mask there is promoted to accepted. Returns the objects accepted."""
        name, idx = self.sequence_of(dataset, index)
        tr = self.track(dataset, index, model)
        pos = idx.index(int(index))
        for k, m in (masks or {}).items():
            tr.accept(int(k), pos, m)
        return sorted(set(tr.accept_frame(pos)) | {int(k) for k in (masks or {})})

    def timeline(self, dataset: RGBDDataset | str | Path, index: int, *, model: str) -> dict[str, Any]:
        """{"sequence", "indices": dataset indices, "objects": {id: [state per frame, '' = none]},
        "flagged": {id: [dataset indices]}} of the sequence holding frame `index`."""
        name, idx = self.sequence_of(dataset, index)
        tr = self.track(dataset, index, model)
        return {"sequence": name, "indices": list(idx),
                "objects": {k: tr.states(k) for k in tr.objects()},
                "flagged": {k: [idx[f] for f in tr.flagged(k)] for k in tr.objects()}}

    def sequence_mask(self, dataset: RGBDDataset | str | Path, index: int, *, model: str, obj: int) -> tuple[np.ndarray, str] | None:
        """(bool[H, W] mask, state) of object `obj` at dataset frame `index`, None where the track has none."""
        name, idx = self.sequence_of(dataset, index)
        fm = self.track(dataset, index, model).get(obj, idx.index(int(index)))
        return None if fm is None else (fm.mask, fm.state)

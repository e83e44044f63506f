"""Image-embedding cache: a thread-safe in-memory LRU with an optional on-disk layer (safetensors, atomic writes).

Keys are `EmbeddingKey(model_id, adapter_id, content_hash, transform)`: the base weights, the encoder state
(adapter version and identity), the frame content (`RGBDFrame.content_hash()`) and the transform (the image
preprocessing, plus e.g. a depth-fusion head applied to the embedding). A key names one embedding exactly, so
entries never go stale; changing an adapter's weights changes its id.

The disk layer is shared between processes (two studios on one workspace): every write goes to a unique temp
file renamed onto the key's file, so two writers of one key both leave a whole file (the last rename wins) and a
reader never sees half of one. A file that cannot be read, or whose recorded key is not the one asked for, is a
miss: the caller recomputes and the file is rewritten.
"""

from __future__ import annotations

import hashlib
import logging
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import torch
from safetensors import SafetensorError
from safetensors import safe_open
from safetensors.torch import save_file

from backend.atomic import atomic_path

__all__ = ["EmbeddingKey", "CacheStats", "EmbeddingCache"]

log = logging.getLogger("repsam.cache")
MAX_ABS = 1e4  # an embedding leaves SAM's neck through a LayerNorm: values beyond this are a damaged file


class EmbeddingKey(NamedTuple):
    """Identity of one image embedding.

    Args:
        model_id: id of the base weights (`LoadedModel.model_id`).
        adapter_id: encoder state: `base`, `<adapter>#v<n>`, plus `|<transform id>` when a transform was applied.
        content_hash: hash of the image (and depth) content.
        transform: what was done to the image and the embedding: the preprocessing (`resize-longest:<side>`),
            plus `|<transform id>` when an embedding transform (depth fusion) was applied.
    """

    model_id: str
    adapter_id: str
    content_hash: str
    transform: str = ""

    def filename(self) -> str:
        """A file name safe on every filesystem, unique per key."""
        return hashlib.blake2b("\x1f".join(self).encode(), digest_size=16).hexdigest() + ".safetensors"


@dataclass
class CacheStats:
    """Counters since the cache was made: memory hits, disk hits, misses, evictions, unreadable disk files."""

    hits: int = 0
    disk_hits: int = 0
    misses: int = 0
    evictions: int = 0
    disk_errors: int = 0


class EmbeddingCache:
    """LRU of image embeddings (CPU tensors), optionally backed by a folder of safetensors files.

    Args:
        max_items: embeddings kept in memory (sam-tiny: 128 KB each, ViT-B/L/H: 4 MB each).
        disk_dir: folder for the on-disk layer (e.g. `<workspace>/cache/embeddings`), or None for memory only.
    """

    def __init__(self, max_items: int = 32, *, disk_dir: str | Path | None = None) -> None:
        if max_items < 1:
            raise ValueError(f"EmbeddingCache.max_items must be >= 1, got {max_items}")
        self.max_items = max_items
        self.disk_dir = None if disk_dir is None else Path(disk_dir)
        self._items: OrderedDict[EmbeddingKey, torch.Tensor] = OrderedDict()
        self._lock = threading.Lock()
        self.stats = CacheStats()

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)

    def __contains__(self, key: EmbeddingKey) -> bool:
        with self._lock:
            if key in self._items:
                return True
        return self.disk_dir is not None and (self.disk_dir / key.filename()).exists()

    def get(self, key: EmbeddingKey, *, shape: tuple[int, ...] | None = None) -> torch.Tensor | None:
        """The cached embedding float[1, C, h, w] (CPU) or None; a disk hit is promoted to memory.

        Args:
            key: the embedding's identity.
            shape: the shape the caller can use ((1, C, h, w) of its model); an entry of another shape is a miss
                (and a disk file of another shape is removed), never served.
        """
        with self._lock:
            if key in self._items and (shape is None or tuple(self._items[key].shape) == tuple(shape)):
                self._items.move_to_end(key)
                self.stats.hits += 1
                return self._items[key]
        t = self._read_disk(key, shape)
        with self._lock:
            if t is None:
                self.stats.misses += 1
                return None
            self.stats.disk_hits += 1
            self._insert(key, t)
        return t

    def put(self, key: EmbeddingKey, embedding: torch.Tensor) -> torch.Tensor:
        """Store an embedding (detached, moved to the CPU) in memory and, when configured, on disk; returns the
        stored tensor."""
        t = embedding.detach().to("cpu").contiguous()
        with self._lock:
            self._insert(key, t)
        if self.disk_dir is not None:
            try:
                self._write_disk(key, t)
            except (OSError, SafetensorError) as e:  # a full or read-only disk costs only the cache, never the result
                with self._lock:
                    self.stats.disk_errors += 1
                log.warning("could not write the embedding cache file of %s: %s", key, e)
        return t

    def clear(self, *, disk: bool = False) -> None:
        """Forget every in-memory entry; `disk=True` also deletes the on-disk files."""
        with self._lock:
            self._items.clear()
        if disk and self.disk_dir is not None and self.disk_dir.exists():
            for p in self.disk_dir.glob("*.safetensors"):
                p.unlink(missing_ok=True)

    def _insert(self, key: EmbeddingKey, t: torch.Tensor) -> None:
        self._items[key] = t
        self._items.move_to_end(key)
        while len(self._items) > self.max_items:
            self._items.popitem(last=False)
            self.stats.evictions += 1

    def _read_disk(self, key: EmbeddingKey, shape: tuple[int, ...] | None = None) -> torch.Tensor | None:
        if self.disk_dir is None:
            return None
        p = self.disk_dir / key.filename()
        if not p.exists():
            return None
        try:
            st = p.stat()
            with safe_open(str(p), framework="pt") as fh:
                meta = fh.metadata() or {}
                if tuple(meta.get(f, "") for f in EmbeddingKey._fields) != tuple(key):
                    raise ValueError(f"{p.name} holds another key: {meta}")
                t = fh.get_tensor("embedding")
            if (t.ndim != 4 or t.dtype not in (torch.float32, torch.float16, torch.bfloat16)
                    or (shape is not None and tuple(t.shape) != tuple(shape))
                    or not torch.isfinite(t).all() or float(t.abs().max()) > MAX_ABS):
                raise ValueError(f"{p.name} holds no usable embedding: {t.dtype}{list(t.shape)}")
            return t
        except FileNotFoundError:  # removed meanwhile (another process found it damaged)
            return None
        except (SafetensorError, OSError, KeyError, ValueError, RuntimeError):
            # a damaged cache file is a miss (counted): the embedding is recomputed and the file rewritten.
            # Only the file that was read is removed, not one another process has put there meanwhile.
            with self._lock:
                self.stats.disk_errors += 1
            try:
                now = p.stat()
                if (now.st_ino, now.st_mtime_ns) == (st.st_ino, st.st_mtime_ns):
                    p.unlink()
            except (OSError, UnboundLocalError):
                pass
            return None

    def _write_disk(self, key: EmbeddingKey, t: torch.Tensor) -> None:
        assert self.disk_dir is not None
        self.disk_dir.mkdir(parents=True, exist_ok=True)
        with atomic_path(self.disk_dir / key.filename()) as tmp:
            save_file({"embedding": t}, str(tmp), metadata=dict(zip(EmbeddingKey._fields, key)))

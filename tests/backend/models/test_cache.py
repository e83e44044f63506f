"""EmbeddingCache: LRU order, disk layer (atomic, survives a new process-level instance), damage, threads."""

from __future__ import annotations

import threading

import pytest
import torch

from backend.models.cache import EmbeddingCache, EmbeddingKey


def _key(i: int, adapter: str = "base") -> EmbeddingKey:
    return EmbeddingKey("m", adapter, f"h{i}")


def test_lru_evicts_least_recently_used():
    c = EmbeddingCache(2)
    c.put(_key(0), torch.zeros(1))
    c.put(_key(1), torch.ones(1))
    assert c.get(_key(0)) is not None  # 0 is now most recent
    c.put(_key(2), torch.full((1,), 2.0))
    assert _key(1) not in c and _key(0) in c and _key(2) in c
    assert c.get(_key(1)) is None
    assert (c.stats.hits, c.stats.misses, c.stats.evictions) == (1, 1, 1)
    assert c.get(_key(0, adapter="lora#v1")) is None  # the adapter is part of the key
    with pytest.raises(ValueError, match="max_items"):
        EmbeddingCache(0)


def test_disk_layer_persists_and_is_atomic(tmp_path):
    t = torch.randn(1, 8, 4, 4)
    EmbeddingCache(4, disk_dir=tmp_path).put(_key(0), t)
    assert sorted(p.name for p in tmp_path.iterdir()) == [_key(0).filename()]  # no temp files left behind
    fresh = EmbeddingCache(4, disk_dir=tmp_path)
    got = fresh.get(_key(0))
    assert torch.equal(got, t) and fresh.stats.disk_hits == 1
    assert fresh.get(_key(0)) is got and fresh.stats.hits == 1  # promoted to memory
    fresh.clear(disk=True)
    assert fresh.get(_key(0)) is None and not list(tmp_path.glob("*.safetensors"))


def test_damaged_disk_file_is_a_counted_miss(tmp_path):
    c = EmbeddingCache(4, disk_dir=tmp_path)
    c.put(_key(0), torch.randn(1, 4, 2, 2))
    p = tmp_path / _key(0).filename()
    p.write_bytes(p.read_bytes()[:20])
    fresh = EmbeddingCache(4, disk_dir=tmp_path)
    assert fresh.get(_key(0)) is None
    assert fresh.stats.disk_errors == 1 and not p.exists()


def test_concurrent_use_keeps_the_bound_and_the_values():
    c = EmbeddingCache(8)
    errors = []

    def work(w: int) -> None:
        for i in range(200):
            k = _key((w * 7 + i) % 20)
            c.put(k, torch.full((1,), float(int(k.content_hash[1:]))))
            got = c.get(k)
            if got is not None and got.item() != float(int(k.content_hash[1:])):
                errors.append(k)
            if len(c) > 8:
                errors.append("bound")

    threads = [threading.Thread(target=work, args=(w,)) for w in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert not errors and len(c) == 8

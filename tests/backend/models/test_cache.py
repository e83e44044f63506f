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


def _hammer(disk_dir: str, value: float, rounds: int, q) -> None:
    """A second process: write one key over and over, reading it back between writes."""
    c = EmbeddingCache(1, disk_dir=disk_dir)
    bad = 0
    for _ in range(rounds):
        c.put(_key(0), torch.full((1, 4, 8, 8), value))
        c.clear()
        got = c.get(_key(0))
        if got is None or got.shape != (1, 4, 8, 8) or float(got.flatten()[0]) not in (1.0, 2.0) \
                or not torch.all(got == got.flatten()[0]):
            bad += 1
    q.put(bad)


def test_two_processes_writing_one_key_leave_a_whole_file(tmp_path):
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    procs = [ctx.Process(target=_hammer, args=(str(tmp_path), v, 60, q)) for v in (1.0, 2.0)]
    for p in procs:
        p.start()
    bad = [q.get(timeout=120) for _ in procs]
    for p in procs:
        p.join(timeout=60)
    assert bad == [0, 0]  # every read saw one writer's whole tensor, never a torn or missing file
    assert [p.name for p in tmp_path.iterdir()] == [_key(0).filename()]  # no temp files left behind
    got = EmbeddingCache(1, disk_dir=tmp_path).get(_key(0))
    assert got is not None and float(got.flatten()[0]) in (1.0, 2.0)


def test_a_file_holding_another_key_or_garbage_values_is_a_miss(tmp_path):
    from safetensors.torch import save_file

    c = EmbeddingCache(4, disk_dir=tmp_path)
    p = tmp_path / _key(0).filename()
    save_file({"embedding": torch.ones(1, 4, 2, 2)}, str(p), metadata=dict(zip(EmbeddingKey._fields, _key(1))))
    assert c.get(_key(0)) is None and c.stats.disk_errors == 1 and not p.exists()
    save_file({"embedding": torch.full((1, 4, 2, 2), float("nan"))}, str(p),
              metadata=dict(zip(EmbeddingKey._fields, _key(0))))
    assert c.get(_key(0)) is None and c.stats.disk_errors == 2
    c.put(_key(0), torch.ones(1, 4, 2, 2))  # the recomputed embedding replaces it
    assert torch.equal(EmbeddingCache(4, disk_dir=tmp_path).get(_key(0)), torch.ones(1, 4, 2, 2))

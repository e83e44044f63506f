"""The on-disk embedding cache never costs more than itself (issue 35, item 7): on a full disk `set_image` still
works (the file is just not written), and a file with the right key but the wrong shape or absurd values is a
miss that gets replaced, never a hit that breaks every `predict`."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from backend.models.cache import EmbeddingCache, EmbeddingKey
from backend.models.predictor import SamPredictor
from backend.models.prompt import Prompt


@pytest.fixture
def full_disk(tmp_path):
    """A 64 KiB tmpfs (one sam-tiny embedding is larger); skipped where this process may not mount."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    yield mnt
    subprocess.run(["umount", str(mnt)], check=True)


def test_a_full_disk_costs_only_the_cache(tiny, frame, full_disk):
    cache = EmbeddingCache(2, disk_dir=full_disk / "embeddings")
    p = SamPredictor(tiny, cache=cache)
    p.set_image(frame)  # safetensors fails with ENOSPC inside: a counted disk error, not an exception
    assert cache.stats.disk_errors >= 1
    assert p.predict(Prompt.point(frame.width // 2, frame.height // 2)).masks.shape[-2:] == (frame.height, frame.width)
    assert list((full_disk / "embeddings").iterdir()) == []  # no temp file left on the full disk


@pytest.mark.parametrize("bad", ["shape", "values", "dtype"])
def test_a_wrong_entry_under_the_right_key_is_a_miss_and_replaced(tiny, frame, tmp_path, bad):
    disk = tmp_path / "embeddings"
    p = SamPredictor(tiny, cache=EmbeddingCache(2, disk_dir=disk))
    p.set_image(frame)
    (path,) = [f for f in disk.iterdir() if f.suffix == ".safetensors"]
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as fh:
        meta, good = fh.metadata(), fh.get_tensor("embedding")
    wrong = {"shape": torch.zeros(1, 8, 4, 4), "values": torch.full_like(good, 1e30),
             "dtype": good.to(torch.float64)}[bad]
    save_file({"embedding": wrong}, str(path), metadata=meta)
    cache = EmbeddingCache(2, disk_dir=disk)  # a fresh process: only the disk layer knows the key
    again = SamPredictor(tiny, cache=cache)
    again.set_image(frame)
    assert cache.stats.disk_errors == 1 and cache.stats.disk_hits == 0
    out = again.predict(Prompt.point(frame.width // 2, frame.height // 2))
    assert np.isfinite(out.scores).all()
    with safe_open(str(path), framework="pt") as fh:  # the recomputed embedding replaced the bad file
        assert torch.equal(fh.get_tensor("embedding"), good)

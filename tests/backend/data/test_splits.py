"""Seeded split helpers: disjoint, covering, deterministic, proportional, stable per stratum."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.data.splits import SplitConfig, partition, split_by_group, split_per_stratum


def test_config_validation_and_json_round_trip():
    c = SplitConfig(train=0.8, val=0.1, test=0.1, seed=7)
    assert SplitConfig.from_json(c.to_json()) == c
    with pytest.raises(ValueError, match="SplitConfig.val"):
        SplitConfig(train=0.5, val=1.5, test=0.0)
    with pytest.raises(ValueError, match="must be 1"):
        SplitConfig(train=0.5, val=0.1, test=0.1)
    with pytest.raises(ValueError, match="seed"):
        SplitConfig(seed=-1)


@settings(max_examples=40, deadline=None)
@given(n=st.integers(0, 200), seed=st.integers(0, 10**6))
def test_partition_covers_disjoint_and_proportional(n, seed):
    items = [f"s{i:03d}" for i in range(n)]
    parts = partition(items[::-1], fractions=(0.7, 0.15, 0.15), seed=seed)
    assert sorted(sum(parts, [])) == items
    assert parts == partition(items, fractions=(0.7, 0.15, 0.15), seed=seed)  # input order doesn't matter
    if n >= 3:
        assert all(parts) and abs(len(parts[2]) - 0.15 * n) <= 1.0
        assert abs(len(parts[0]) - 0.7 * n) <= 2.0


def test_groups_never_straddle_splits():
    ids = [f"seq{g}/{i}" for g in range(20) for i in range(3)]
    out = split_by_group(ids, lambda i: i.split("/")[0], config=SplitConfig(seed=3))
    seen = {name: {i.split("/")[0] for i in v} for name, v in out.items()}
    assert not (seen["train"] & seen["val"]) and not (seen["val"] & seen["test"]) and not (seen["train"] & seen["test"])
    assert len(seen["train"]) == 14 and len(seen["val"]) == 3 and len(seen["test"]) == 3
    assert split_by_group(ids, lambda i: i.split("/")[0], config=SplitConfig(seed=4)) != out


def test_strata_are_independent():
    a = [f"A/{i}" for i in range(20)]
    b = [f"B/{i}" for i in range(20)]
    only_a = split_per_stratum(a, lambda i: i[0])
    both = split_per_stratum(a + b, lambda i: i[0])
    assert [i for i in both["test"] if i.startswith("A")] == only_a["test"]  # adding B leaves A's split alone
    assert sum(i.startswith("B") for i in both["test"]) == 3

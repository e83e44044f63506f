"""Prompt: normalisation, validation against an image, JSON round-trip."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.errors import PromptError
from backend.models.prompt import Prompt


def test_shapes_are_normalised():
    p = Prompt(points=[10, 20], labels=[1])
    assert p.points.shape == (1, 2) and p.points.dtype == np.float64 and p.labels.dtype == np.int64
    q = Prompt(box=(1, 2, 30, 40), mask_input=np.zeros((1, 1, 8, 8)))
    assert q.n_points == 0 and q.points.shape == (0, 2) and q.box.shape == (4,) and q.mask_input.shape == (8, 8)
    r = Prompt.point(3, 4, positive=False).with_points([[5, 6]], [1])
    assert r.labels.tolist() == [0, 1] and r.points.tolist() == [[3, 4], [5, 6]]


@pytest.mark.parametrize("kwargs, match", [
    (dict(points=[[1, 2], [3, 4]], labels=[1]), "2 points but 1 labels"),
    (dict(points=[[1, 2, 3]], labels=[1]), r"\[N, 2\]"),
    (dict(points=[[1, 2]], labels=[2]), "1 \\(positive\\) or 0"),
    (dict(points=[[np.nan, 2]], labels=[1]), "NaN"),
    (dict(box=[1, 2, 3]), "4 numbers"),
    (dict(box=[10, 10, 5, 20]), "x1 <= x2"),
    (dict(box=[0, 0, 5, 5], mask_input=np.zeros((2, 4, 4))), "mask_input"),
    (dict(points=[["a", 1]], labels=[1]), "not numeric"),
])
def test_malformed_prompts_raise_prompt_error(kwargs, match):
    with pytest.raises(PromptError, match=match):
        Prompt(**kwargs)


def test_validation_against_the_image():
    hw = (48, 64)
    Prompt(points=[[0, 0], [63, 47], [-0.5, 47.5]], labels=[1, 0, 1]).validate(hw)
    Prompt(box=[0, 0, 64, 48]).validate(hw)  # a box may touch the outer border
    with pytest.raises(PromptError, match="empty"):
        Prompt().validate(hw)
    with pytest.raises(PromptError, match="mask_input alone"):
        Prompt(mask_input=np.zeros((4, 4))).validate(hw)
    with pytest.raises(PromptError, match=r"point 1 at \(x=64, y=3\) is outside the 64x48 image"):
        Prompt(points=[[1, 1], [64, 3]], labels=[1, 1]).validate(hw)
    with pytest.raises(PromptError, match="outside"):
        Prompt(points=[[1, -1]], labels=[1]).validate(hw)
    with pytest.raises(PromptError, match="extends outside"):
        Prompt(box=[0, 0, 70, 10]).validate(hw)


coords = st.floats(-0.5, 99.5, allow_nan=False)
box_coords = st.floats(0, 99, allow_nan=False)


@settings(max_examples=40, deadline=None)
@given(pts=st.lists(st.tuples(coords, coords, st.integers(0, 1)), max_size=5),
       box=st.none() | st.tuples(box_coords, box_coords, box_coords, box_coords))
def test_json_round_trip(pts, box):
    if box is not None:
        box = (min(box[0], box[2]), min(box[1], box[3]), max(box[0], box[2]), max(box[1], box[3]))
    p = Prompt(points=[(x, y) for x, y, _ in pts], labels=[lab for *_, lab in pts], box=box,
               mask_input=np.arange(16, dtype=np.float32).reshape(4, 4) if pts else None)
    q = Prompt.from_dict(json.loads(json.dumps(p.to_dict())))
    assert q == p
    if not p.is_empty:
        assert q.validate((100, 100)) is q


def test_unknown_fields_in_json_are_rejected():
    with pytest.raises(PromptError, match="unknown prompt fields"):
        Prompt.from_dict({"points": [], "labels": [], "boxes": [1, 2, 3, 4]})

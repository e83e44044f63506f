"""Propagated masks enter an annotation session marked as such, one per object and frame; accepting the frame
promotes them; the status survives a save and load; a bad status is refused."""

import numpy as np
import pytest

from backend.sessions import AnnotationSession, SessionError


def test_propagated_masks_are_replaced_per_object_promoted_and_saved(tmp_path):
    s = AnnotationSession(tmp_path, "seq")
    m = np.zeros((8, 8), bool)
    m[2:5, 2:5] = True
    s.add(m, dataset="d", frame_index=3, label="mug", status="propagated", obj=1)
    s.add(m, dataset="d", frame_index=3, label="mug", status="propagated", obj=1)  # propagated again
    s.add(m, dataset="d", frame_index=3, label="box", status="propagated", obj=2)
    s.add(m, dataset="d", frame_index=4, label="mug", status="propagated", obj=1)
    assert len(s.for_frame("d", 3)) == 2 and {a.status for a in s.annotations} == {"propagated"}
    ids = s.promote("d", 3)
    assert len(ids) == 2 and [a.status for a in s.for_frame("d", 4)] == ["propagated"]
    again = AnnotationSession.load(tmp_path, "seq")
    assert {(a.frame_index, a.obj, a.status) for a in again.annotations} == {
        (3, 1, "accepted"), (3, 2, "accepted"), (4, 1, "propagated")}
    with pytest.raises(SessionError, match="status"):
        s.add(m, dataset="d", frame_index=0, label="mug", status="maybe")

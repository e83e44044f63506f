"""The Sequence tab's timeline text: one row per object, a glyph per frame, the current frame bracketed."""

from repsam_ui.sequence_panel import timeline_markdown


def test_timeline_rows_glyphs_current_frame_and_flagged_list():
    tl = {"sequence": "video-0048", "indices": [10, 11, 12, 13],
          "objects": {3: ["accepted", "propagated", "flagged", ""], 8: ["", "accepted", "propagated", "propagated"]},
          "flagged": {3: [12], 8: []}}
    text = timeline_markdown(tl, 11)
    rows = [r for r in text.splitlines() if r.startswith("obj")]
    assert rows == ["obj   3  A [p] F  · ", "obj   8  · [A] p  p "]
    assert "video-0048" in text and text.endswith("flagged frames: 12")
    tl["flagged"] = {3: [], 8: []}
    assert timeline_markdown(tl, 99).endswith("flagged frames: none")

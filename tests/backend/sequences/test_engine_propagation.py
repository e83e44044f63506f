"""Propagation through the studio's facade (a real Engine, the shipped sam-tiny) on a YCB-Video fixture video:
propagate from a frame, the timeline shows accepted / propagated / flagged per object, a correction at the
flagged frame is accepted and propagation resumes from it; accepting a frame promotes its masks."""

import numpy as np
import pytest

from backend.api import Engine, EngineConfig
from backend.errors import DatasetError, PromptError
from tests.fixtures.sequences import make_ycbv_video

pytestmark = pytest.mark.slow


def test_propagate_flag_correct_resume_through_the_engine(tmp_path):
    make_ycbv_video(tmp_path / "data" / "ycbv", n_frames=5, vanish=8, vanish_at=3)
    with Engine(EngineConfig(data_root=tmp_path / "data", workspace=tmp_path / "ws", disk_cache=False)) as eng:
        ds = eng.open_dataset("ycbv")
        assert list(eng.sequences(ds)) == ["video-0048"]
        f0 = eng.frame(ds, 0)
        eng.propagate(ds, 0, model="sam-tiny", masks={k: f0.instances == k for k in (3, 8)})
        tl = eng.timeline(ds, 0, model="sam-tiny")
        assert tl["indices"] == [0, 1, 2, 3, 4] and tl["objects"][3][0] == "accepted"
        assert tl["objects"][3][1:] == ["propagated"] * 4
        assert tl["objects"][8][1:3] == ["propagated"] * 2 and tl["objects"][8][3] == "flagged"
        assert tl["flagged"] == {3: [], 8: [3]}
        # the user corrects object 8 at the flagged frame (here: it has left, so the correction is elsewhere: a
        # mask at the object's last place in frame 2 would do; any non-empty mask is accepted) and resumes
        fix = np.zeros_like(f0.instances, bool)
        fix[30:50, 40:60] = True
        assert eng.accept_frame(ds, 3, model="sam-tiny", masks={8: fix}) == [3, 8]
        mask, state = eng.sequence_mask(ds, 3, model="sam-tiny", obj=3)
        assert state == "accepted" and mask.any()  # accepting the frame promoted object 3's propagated mask
        seen = []
        eng.propagate(ds, 3, model="sam-tiny", on_frame=seen.append)
        tl = eng.timeline(ds, 0, model="sam-tiny")
        assert seen and tl["objects"][8][3] == "accepted" and tl["objects"][8][4] in ("propagated", "flagged")
        with pytest.raises(PromptError, match="empty"):
            eng.accept_frame(ds, 1, model="sam-tiny", masks={3: np.zeros_like(fix)})
        with pytest.raises(DatasetError, match="in no sequence"):
            eng.timeline(ds, 99, model="sam-tiny")

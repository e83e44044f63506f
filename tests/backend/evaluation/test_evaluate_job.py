"""The `evaluate` job end to end: submitted through the Engine with the studio's model names, run by a real worker
process, listed with its records; paths outside the roots are refused before anything is queued."""

import pytest

from backend.api import Engine, EngineConfig
from backend.data.synthetic import generate
from backend.errors import ConfigError, PathOutsideRootError


@pytest.mark.slow
def test_evaluate_job_runs_on_a_worker_and_the_engine_lists_it(tmp_path):
    generate("transparent", 2, tmp_path / "data" / "transparent", seed=1, width=160, height=120)
    eng = Engine(EngineConfig(data_root=tmp_path / "data", workspace=tmp_path / "ws"))
    try:
        with pytest.raises(PathOutsideRootError):
            eng.submit_evaluation(["sam-tiny"], "../elsewhere")
        with pytest.raises(ConfigError, match="unknown model"):
            eng.submit_evaluation(["nope"], "transparent")
        jid = eng.submit_evaluation(["sam-tiny", "sam-tiny+lora"], "transparent", split=None, prompt="point",
                                    max_frames=1, name="one")
        eng.start_worker()
        st = eng.queue.wait(jid, timeout=300)
        assert st.state.value == "succeeded", "\n".join(eng.job_log(jid))
        # the job filled the workspace's on-disk embedding cache (one embedding per model and frame)
        assert len(list((tmp_path / "ws" / "cache" / "embeddings").glob("*.safetensors"))) >= 2
        (info,) = eng.evaluations()
        assert info.name == "one" and info.complete and info.models == ("sam-tiny", "sam-tiny+lora")
        recs = eng.evaluation_records("one")
        assert {r["model"] for r in recs} == {"sam-tiny", "sam-tiny+lora"} and all(r["prompt"] == "point" for r in recs)
        assert recs == sorted(recs, key=lambda r: r["iou"])
        fb = eng.fixed_broken("one", "sam-tiny", "sam-tiny+lora")
        assert fb["n"] == len(recs) // 2
        s = eng.failures_to_session("one", "sam-tiny", n=5)
        assert len(s.todo) == 1 and s.todo[0]["dataset"] == "transparent"  # one frame, listed once
    finally:
        eng.close()

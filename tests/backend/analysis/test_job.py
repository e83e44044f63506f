"""The `cka` job kind end to end: submitted through the Engine, run by a real worker process."""

import json

import pytest

from backend.api import Engine, EngineConfig
from backend.errors import ConfigError, PathOutsideRootError
from tests.fixtures.datasets import make_ocid


@pytest.mark.slow
def test_cka_job_writes_a_report_the_engine_lists(tmp_path):
    data = tmp_path / "data"
    make_ocid(data / "a" / "OCID-dataset", frames_per_seq=2)
    make_ocid(data / "b" / "OCID-dataset", frames_per_seq=2, noise=8.0)
    eng = Engine(EngineConfig(data_root=data, workspace=tmp_path / "ws", models=("random:sam-tiny",)))
    try:
        with pytest.raises(PathOutsideRootError):
            eng.submit_job("cka", {"model": "random:sam-tiny", "source": "../x", "target": "b/OCID-dataset"})
        with pytest.raises(ConfigError):
            eng.submit_job("cka", {"model": "random:sam-tiny", "source": "a/OCID-dataset",
                                   "target": "b/OCID-dataset", "seeds": 0})
        jid = eng.submit_job("cka", {"model": "random:sam-tiny", "source": "a/OCID-dataset",
                                     "target": "b/OCID-dataset", "n_images": 2, "seeds": 2, "name": "t"})
        eng.start_worker()
        st = eng.queue.wait(jid, timeout=240)
        assert st.state.value == "succeeded", "\n".join(eng.job_log(jid))
        reports = eng.cka_reports()
        assert reports and reports[0].path.name == "t.json"
        r = reports[0]
        assert r.measure == "domain" and len(r.layers) == 12
        assert all(0.0 <= layer.value <= 1.0 + 1e-9 for layer in r.layers)
        assert json.loads((tmp_path / "ws" / "analysis" / "t.json").read_text())["measure"] == "domain"
        plan = eng.plan_ranks(r, "regimes")
        assert set(plan.ranks) == set(range(12)) and plan.trainable_params > 0
    finally:
        eng.close()

"""The Engine facade with real parts: a real OCID-layout dataset on disk and a real (random-init) sam-tiny."""

import threading

import numpy as np
import pytest

from backend.api import Engine, EngineConfig, FinetuneConfig, MaskPrediction, MissingReportError, RankPlan
from backend.errors import ModelError, PathOutsideRootError
from backend.models.prompt import Prompt
from tests.fixtures.datasets import make_ocid
from tests.helpers import make_engine


@pytest.fixture
def engine(tmp_path):
    data = tmp_path / "data"
    make_ocid(data / "OCID-dataset", frames_per_seq=1)
    eng = make_engine(data, tmp_path / "ws", models=("random:sam-tiny",))  # its own model: the tests watch its cache
    yield eng
    eng.close()


def test_list_and_open_datasets_under_the_root(engine):
    infos = engine.list_datasets()
    assert [i.fmt for i in infos] == ["ocid"]
    ds = engine.open_dataset(infos[0].name)
    assert len(ds) == infos[0].frames > 0
    f = engine.frame(ds, 0)
    pts, cols, pix = engine.point_cloud(f)
    assert pts.shape[0] == cols.shape[0] == pix.shape[0] == int((f.depth > 0).sum())
    with pytest.raises(PathOutsideRootError):
        engine.open_dataset("../")


def test_segment_returns_full_resolution_masks_and_caches_the_embedding(engine):
    f = engine.frame(engine.open_dataset(engine.list_datasets()[0].name), 0)
    names = [m.name for m in engine.list_models()]
    assert names == ["random:sam-tiny"]
    assert not engine.list_models()[0].pretrained and "random init" in engine.list_models()[0].label
    k = int(f.instance_ids[0])
    ys, xs = np.nonzero(f.instances == k)
    prompt = Prompt(points=np.array([[xs.mean(), ys.mean()]]), labels=np.array([1]))
    first = engine.segment(f, prompt, models=names)["random:sam-tiny"]
    assert first.masks.shape == (1, f.height, f.width) and first.masks.dtype == bool
    again = engine.segment(f, prompt, models=names)["random:sam-tiny"]
    assert again.timings["cache_hit"] and not first.timings["cache_hit"]
    np.testing.assert_array_equal(first.masks, again.masks)
    three = engine.segment(f, prompt, models=names, multimask=True)["random:sam-tiny"]
    assert three.masks.shape[0] == 3 and isinstance(three, MaskPrediction)
    # the kept one of three is the best-scored candidate, picked by MaskPrediction.best only
    np.testing.assert_array_equal(first.masks[0], three.masks[three.best])
    assert three.ranked[0] == three.best and sorted(three.ranked) == [0, 1, 2]
    # sam-tiny's masks come through the guided filter, also when one of the three is kept; refine=False: bilinear
    assert first.upscale == three.upscale == "guided"
    plain = engine.segment(f, prompt, models=names, refine=False)["random:sam-tiny"]
    assert plain.upscale == "bilinear" and plain.masks.shape == first.masks.shape
    with pytest.raises(ModelError, match="unknown model"):
        engine.segment(f, prompt, models=["nope"])


def test_score_mask_matches_the_overlapping_instance(engine):
    f = engine.frame(engine.open_dataset(engine.list_datasets()[0].name), 0)
    k = int(f.instance_ids[-1])
    gt = f.instances == k
    s = engine.score_mask(f, gt)
    assert s["instance_id"] == k and s["iou"] == 1.0 and s["boundary_f1"] == 1.0
    half = gt.copy()
    ys, xs = np.nonzero(gt)
    half[ys[: len(ys) // 2], xs[: len(xs) // 2]] = False
    s2 = engine.score_mask(f, half)
    assert s2["instance_id"] == k and 0.3 < s2["iou"] < 0.7


def _frame_and_prompt(engine):
    f = engine.frame(engine.open_dataset(engine.list_datasets()[0].name), 0)
    k = int(f.instance_ids[0])
    ys, xs = np.nonzero(f.instances == k)
    return f, Prompt(points=np.array([[xs.mean(), ys.mean()]]), labels=np.array([1]))


def test_prefetch_fills_the_disk_cache_that_a_restarted_engine_reads(engine, tmp_path):
    f, prompt = _frame_and_prompt(engine)
    job = engine.prefetch(f, ["random:sam-tiny"])
    assert job.wait(120) and job.ready and not job.errors and job.done["random:sam-tiny"] > 0
    assert engine.is_embedded(f, "random:sam-tiny")
    hit = engine.segment(f, prompt, models=["random:sam-tiny"])["random:sam-tiny"]
    assert hit.timings["cache_hit"]  # the click only decoded
    files = list(engine.embedding_cache_dir.glob("*.safetensors"))
    assert files
    again = Engine(EngineConfig(data_root=engine.config.data_root, workspace=engine.config.workspace,
                                models=("random:sam-tiny",)))
    try:
        p = again.segment(f, prompt, models=["random:sam-tiny"])["random:sam-tiny"]
        assert p.timings["cache_hit"]  # from disk: no recompute after a restart
        np.testing.assert_array_equal(p.masks, hit.masks)
        for x in files:  # damaged files are recomputed, not a crash
            x.write_bytes(b"not a safetensors file")
        fresh = Engine(EngineConfig(data_root=engine.config.data_root, workspace=engine.config.workspace,
                                    models=("random:sam-tiny",)))
        q = fresh.segment(f, prompt, models=["random:sam-tiny"])["random:sam-tiny"]
        assert not q.timings["cache_hit"] and fresh._cache.stats.disk_errors >= 1
        np.testing.assert_array_equal(q.masks, hit.masks)
        fresh.close()
    finally:
        again.close()


def test_cancelled_prefetch_drops_work_not_started(engine):
    f, _ = _frame_and_prompt(engine)
    gate = threading.Event()
    engine._embed_pool.submit(gate.wait, 60)  # keep the engine's one thread busy until the job is cancelled
    job = engine.prefetch(f, ["random:sam-tiny"])
    fired = []
    job.on_ready(fired.append)
    job.cancel()
    gate.set()
    engine._embed_pool.submit(lambda: None).result(timeout=60)  # everything queued before it has run or was dropped
    assert not job.wait(0) and not fired and not engine.is_embedded(f, "random:sam-tiny")


def test_corrective_click_uses_the_previous_logits(engine):
    f, prompt = _frame_and_prompt(engine)
    name = "random:sam-tiny"
    first = engine.segment(f, prompt, models=[name])[name]
    x, y = prompt.points[0]
    two = Prompt(points=np.array([[x, y], [x + 3, y + 2]]), labels=np.array([1, 1]))
    plain = engine.segment(f, two, models=[name])[name]
    fed = engine.segment(f, two, models=[name], mask_inputs={name: first.low_res_logits[0]})[name]
    assert fed.k == plain.k == 1
    assert not np.array_equal(fed.low_res_logits, plain.low_res_logits)  # the mask input reached the decoder


def test_rank_plan_never_borrows_another_models_report(engine):
    assert any(r.model == "sam-tiny" for r in engine.cka_reports())  # shipped, of another model
    with pytest.raises(MissingReportError, match="random:sam-tiny.*sam-tiny only"):
        engine.rank_plan("random:sam-tiny", "regimes")
    tiny = Engine(EngineConfig(data_root=engine.config.data_root, workspace=engine.config.workspace,
                               models=("sam-tiny",)))
    try:
        plan = tiny.rank_plan("sam-tiny+repsam" if "sam-tiny+repsam" in [m.name for m in tiny.list_models()]
                              else "sam-tiny", "regimes")
        assert isinstance(plan, RankPlan) and len(plan.ranks) == 12
    finally:
        tiny.close()


def test_submit_finetune_takes_a_config_and_confines_its_paths(engine):
    name = engine.list_datasets()[0].name
    cfg = FinetuneConfig(dataset=name, steps=2, workspace="/elsewhere", run_name="t1")
    jid = engine.submit_finetune(cfg)
    st = engine.job(jid)
    assert st.kind == "finetune" and st.config["workspace"] == str(engine.config.workspace.resolve())
    assert st.config["dataset"] == str((engine.config.data_root / name).resolve())
    assert FinetuneConfig.from_dict(st.config).run_name == "t1"
    with pytest.raises(PathOutsideRootError):
        engine.submit_finetune(FinetuneConfig(dataset="../../etc"))

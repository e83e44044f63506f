"""Dataset-level evaluation on a generated transparent domain: records agree with the predictor the studio uses,
attributes come from the frame, glass is broken out by material, an interrupted run resumes without repeats."""

import json

import numpy as np
import pytest
import torch

from backend.data import open_dataset
from backend.data.synthetic.generate import generate
from backend.evaluation.__main__ import run
from backend.evaluation.breakdown import bin_of, fixed_broken, summarize
from backend.evaluation.runner import EvaluationConfig, evaluate_dataset, read_records
from backend.errors import ConfigError
from backend.api import Engine, EngineConfig
from backend.models.prompt import Prompt
from backend.training.metrics import iou

torch.set_num_threads(2)


@pytest.fixture(scope="module")
def transparent(tmp_path_factory):
    return generate("transparent", 3, tmp_path_factory.mktemp("synth") / "transparent", seed=5, width=320, height=240)


def test_cli_records_agree_with_the_predictor_and_break_glass_out(transparent, tmp_path):
    out = tmp_path / "ev"
    assert run(["--model", "sam-tiny", "--dataset", str(transparent), "--split", "all", "--prompt", "both",
                "--out", str(out)]) == 0
    recs = [r for r in read_records(out / "instances.jsonl") if not r.get("empty")]
    assert recs and {r["prompt"] for r in recs} == {"point", "box"}
    ds = open_dataset(transparent)
    engine = Engine(EngineConfig(data_root=transparent.parent, workspace=tmp_path / "ws", disk_cache=False))
    try:
        for r in recs[:6]:  # the same prompt through the studio's Engine.segment gives the recorded IoU
            frame = ds[r["frame_index"]]
            gt = frame.instances == r["instance_id"]
            prompt = Prompt(points=np.array([r["point"]]), labels=np.ones(1, np.int64)) if r["prompt"] == "point" \
                else Prompt(box=np.array(r["box"]))
            p = engine.segment(frame, prompt, models=["sam-tiny"])["sam-tiny"]
            assert iou(p.masks[p.best], gt) == pytest.approx(r["iou"], abs=1e-4)
            assert r["area_px"] == int(gt.sum())
            assert r["depth_valid"] == pytest.approx(float((frame.depth[gt] > 0).mean()), abs=1e-4)
    finally:
        engine.close()
    summary = json.loads((out / "summary.json").read_text())
    assert "glass" in summary["bins"]["material"] and summary["complete"]
    glass = summary["by"]["material"]["sam-tiny"]["point"]["glass"]
    assert glass["n"] == sum(r["material"] == "glass" and r["prompt"] == "point" for r in recs)
    assert glass["iou"] == pytest.approx(np.mean([r["iou"] for r in recs if r["material"] == "glass"
                                                  and r["prompt"] == "point"]), abs=1e-9)


def test_a_resumed_run_repeats_nothing_and_another_config_is_refused(transparent, tmp_path):
    cfg = EvaluationConfig(models=("random:sam-tiny",), dataset=str(transparent), split=None, prompt="point",
                           max_frames=2, out=str(tmp_path / "ev"))
    stops = iter([False, True])
    evaluate_dataset(cfg, should_stop=lambda: next(stops, True))  # stopped after the first frame
    first = read_records(tmp_path / "ev" / "instances.jsonl")
    assert {r["frame_index"] for r in first} == {0}
    summary = evaluate_dataset(cfg)
    again = read_records(tmp_path / "ev" / "instances.jsonl")
    keys = [(r["frame_index"], r["model"], r.get("instance_id"), r.get("prompt")) for r in again]
    assert len(keys) == len(set(keys)) and {r["frame_index"] for r in again} == {0, 1} and summary["complete"]
    with pytest.raises(ConfigError, match="another config"):
        evaluate_dataset(EvaluationConfig(models=("sam-tiny",), dataset=str(transparent), out=str(tmp_path / "ev")))


def test_bins_summaries_and_fixed_broken():
    assert bin_of("area_px", 100) == "< 256" and bin_of("area_px", 2000) == "1024-4096"
    assert bin_of("area_px", 1e6) == ">= 16384" and bin_of("mean_depth_m", None) is None
    base = {"dataset": "d", "frame_index": 0, "prompt": "point", "bf1": 0.5, "area_px": 500, "material": "glass"}
    recs = [{**base, "instance_id": i, "model": m, "iou": v}
            for i, (a, b) in enumerate([(0.2, 0.8), (0.9, 0.3), (0.6, 0.7), (0.4, 0.4)])
            for m, v in (("zs", a), ("lora", b))]
    fb = fixed_broken(recs, "zs", "lora")
    assert (fb["n"], fb["better"], fb["worse"], fb["equal"], fb["fixed"], fb["broken"]) == (4, 2, 1, 1, 1, 1)
    s = summarize(recs)
    assert s["overall"]["zs"]["point"]["iou"] == pytest.approx(0.525)
    assert s["by"]["area_px"]["lora"]["point"]["256-1024"]["n"] == 4 and s["bins"]["material"] == ["glass"]


def test_bad_files_never_lose_records_crash_the_cli_or_hide_other_evaluations(transparent, tmp_path):
    """Issue 35, item 6: a torn tail then a resume keeps every record; bad lines are skipped and reported (CLI exit
    0, no NaN in summary.json); a damaged config.json is a ConfigError; one bad evaluation hides no other."""
    ws = tmp_path / "ws"
    out = ws / "evaluations" / "good"
    cfg = EvaluationConfig(models=("random:sam-tiny",), dataset=str(transparent), split=None, prompt="point",
                           max_frames=2, out=str(out))
    stops = iter([False, True])
    evaluate_dataset(cfg, should_stop=lambda: next(stops, True))  # frame 0 only
    jsonl = out / "instances.jsonl"
    whole = jsonl.read_bytes()
    n0 = len(read_records(jsonl))
    assert n0 >= 2
    jsonl.write_bytes(whole[:-20])  # killed while writing frame 0's last record
    summary = evaluate_dataset(cfg)  # resumes: the torn batch is redone, then frame 1
    recs = read_records(jsonl)
    assert summary["complete"] and len([r for r in recs if r["frame_index"] == 0]) == n0
    assert all(r["batch"] == sum(q["frame_index"] == r["frame_index"] for q in recs) for r in recs)
    # garbage appended by hand: skipped and reported by the CLI, never a traceback or NaN
    with jsonl.open("ab") as f:
        f.write(b'[1, 2]\n{"foo": 1}\n\xff\xfe\n' + json.dumps({**recs[0], "iou": float("nan")}).encode() + b"\n")
    assert run(["--model", "random:sam-tiny", "--dataset", str(transparent), "--split", "all", "--prompt", "point",
                "--max-frames", "2", "--out", str(out)]) == 0
    text = (out / "summary.json").read_text()
    saved = json.loads(text, parse_constant=lambda c: pytest.fail(f"summary.json holds {c}"))
    assert saved["n_skipped_lines"] == 4 and saved["complete"]
    # other evaluations: one with a damaged config.json, one whose config is a JSON list
    for name, content in (("broken", b'{"models": ['), ("listed", b"[1, 2]"), ("binary", b"\xff\xfe")):
        (ws / "evaluations" / name).mkdir()
        (ws / "evaluations" / name / "config.json").write_bytes(content)
    with pytest.raises(ConfigError, match="damaged"):
        evaluate_dataset(EvaluationConfig(models=("random:sam-tiny",), dataset=str(transparent),
                                          out=str(ws / "evaluations" / "broken")))
    engine = Engine(EngineConfig(data_root=transparent.parent, workspace=ws, models=("random:sam-tiny",)))
    try:
        assert [e.name for e in engine.evaluations()] == ["good"]
        assert len(engine.evaluation_records("good")) == len(recs)
    finally:
        engine.close()


def test_click_protocol_records_replay_through_the_studio_path(transparent, tmp_path):
    out = tmp_path / "clicks"
    assert run(["--model", "sam-tiny", "--dataset", str(transparent), "--split", "all", "--prompt", "clicks",
                "--max-clicks", "3", "--max-frames", "1", "--out", str(out)]) == 0
    recs = [r for r in read_records(out / "instances.jsonl") if not r.get("empty")]
    assert recs and all(r["prompt"] == "clicks" and len(r["ious"]) == 3 for r in recs)
    point = EvaluationConfig(models=("sam-tiny",), dataset=str(transparent), split=None, prompt="point",
                             max_frames=1, out=str(tmp_path / "point"))
    evaluate_dataset(point)
    first = {r["instance_id"]: r["iou"] for r in read_records(tmp_path / "point" / "instances.jsonl")}
    ds = open_dataset(transparent)
    engine = Engine(EngineConfig(data_root=transparent.parent, workspace=tmp_path / "ws", disk_cache=False))
    try:
        for r in recs[:2]:
            assert r["ious"][0] == pytest.approx(first[r["instance_id"]], abs=1e-6)  # click 1 = the point prompt
            frame, gt = ds[r["frame_index"]], ds[r["frame_index"]].instances == r["instance_id"]
            # replaying the recorded clicks as the studio does (corrective clicks refine the previous logits)
            for k, p in enumerate(engine.replay_clicks(frame, r["clicks"], model="sam-tiny")):
                assert iou(p.masks[p.best], gt) == pytest.approx(r["ious"][k], abs=1e-4)
    finally:
        engine.close()
    summary = json.loads((out / "summary.json").read_text())
    eff = summary["effort"]["overall"]["sam-tiny"]
    assert eff["n"] == len(recs) and len(eff["miou_at"]) == 3
    assert eff["miou_at"][-1] == pytest.approx(np.mean([r["ious"][-1] for r in recs]), abs=1e-6)
    assert eff["noc90"] == pytest.approx(np.mean([r["noc90"] for r in recs]))

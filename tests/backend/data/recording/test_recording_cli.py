"""`python -m backend.data.recording inspect / extract` on all three bag kinds, and a recording's frames going
through an annotation session into a fine-tune run and an evaluation."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from backend.data import open_dataset
from backend.data.recording.__main__ import main
from backend.sessions import AnnotationSession
from tests.backend.training.conftest import tiny_config
from tests.fixtures.recordings import aligned_recording, render_rig, stamps

KINDS = {"ros1": "rec.bag", "ros2": "rec_ros2", "mcap": "rec_mcap"}


@pytest.fixture(scope="module")
def rig():
    return render_rig(4, width=48, height=36)


@pytest.mark.parametrize("kind", list(KINDS))
def test_inspect_and_extract_every_bag_kind(tmp_path, rig, kind, capsys):
    bag = aligned_recording(tmp_path / KINDS[kind], rig, kind=kind)
    assert main(["inspect", str(bag)]) == 0
    text = capsys.readouterr().out
    assert f"({kind} bag)" in text and "rgb8 48x36" in text and "16UC1 48x36" in text
    assert "colour: /camera/color/image_raw" in text and "registration: none (depth already aligned" in text
    assert "pairing (bag times): 4 pairs within 15 ms" in text and "missing: nothing" in text
    out = tmp_path / "datasets" / "rec"
    assert main(["extract", str(bag), "--out", str(out), "--every", "2"]) == 0
    ds = open_dataset(out)
    assert ds.fmt == "repsam" and len(ds) == 2
    for j, i in enumerate((0, 2)):
        f = ds[j]
        assert np.array_equal(f.rgb, rig.colour[i].rgb)
        assert np.array_equal(np.round(f.depth * 1000), np.round(rig.colour[i].depth.astype(np.float64) * 1000))
        assert f.intrinsics == rig.colour_k
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["source"] == str(bag.resolve()) and prov["bag_kind"] == kind and prov["config"]["every"] == 2
    assert prov["plan"]["colour_topic"] == "/camera/color/image_raw"
    assert [fr["colour_timestamp_ns"] for fr in prov["frames"]] == [stamps(4)[0], stamps(4)[2]]
    assert main(["extract", str(bag), "--out", str(out)]) == 2  # exists: refused, left as it was
    assert len(open_dataset(out)) == 2


def test_inspect_reports_what_is_missing_and_json(tmp_path, capsys):
    from backend.data.recording.writer import BagWriter

    w = BagWriter(tmp_path / "c.bag", kind="ros1")
    w.image("/cam/color/image_raw", 1, np.zeros((8, 8, 3), np.uint8), "rgb8")
    w.close()
    assert main(["inspect", str(tmp_path / "c.bag")]) == 1
    assert "cannot read as RGB-D" in capsys.readouterr().out
    assert main(["inspect", "--json", str(tmp_path / "c.bag")]) == 1
    rep = json.loads(capsys.readouterr().out)
    assert rep["topics"][0]["encoding"] == "rgb8" and "no depth image topic" in rep["problem"]


def test_the_cli_runs_as_a_module_and_reports_errors_without_a_traceback(tmp_path):
    r = subprocess.run([sys.executable, "-m", "backend.data.recording", "inspect", str(tmp_path / "nope.bag")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "does not exist" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.slow  # a real (one-step) fine-tune: model build and torch start-up, ~30 s on 2 shared cores
def test_recording_frames_go_through_a_session_into_a_finetune_run_and_an_evaluation(tmp_path, rig):
    bag = aligned_recording(tmp_path / "data" / "robot.bag", rig, kind="ros1")
    rec = open_dataset(bag)
    s = AnnotationSession(tmp_path / "ws" / "annotations", "robot")
    for i in range(4):
        f = rec[i]
        s.add(rig.colour[i].instances == rig.colour[i].instance_ids[0], dataset="robot.bag", frame_index=i,
              frame_id=f.meta["frame_id"], label="object")
    paths = s.export(tmp_path / "ws" / "annotations" / "robot" / "export", frame_loader=lambda d, i: rec[i])
    back = open_dataset(paths["root"])
    assert len(back) == 4 and np.array_equal(back[1].rgb, rig.colour[1].rgb)
    assert back[1].meta["source_dataset"] == "robot.bag" and back[1].instance_ids.tolist() == [1]
    rec.close()
    from backend.training.trainer import finetune

    run = finetune(tiny_config(tmp_path / "ws", dataset=str(paths["root"]), steps=1, max_val_frames=1))
    assert (run.run_dir / "train_log.jsonl").is_file() and np.isfinite(run.final_loss)
    # what the Failures tab runs ("all" frames of the annotated recording), with the run just trained
    from backend.evaluation.config import EvaluationConfig
    from backend.evaluation.runner import evaluate_dataset, read_records

    ev = tmp_path / "ws" / "evaluations" / "robot"
    evaluate_dataset(EvaluationConfig(models=(str(run.run_dir),), dataset=str(paths["root"]), split=None,
                                      prompt="point", min_area_px=1, out=str(ev)))
    recs = [r for r in read_records(ev / "instances.jsonl") if not r.get("empty")]
    assert sorted({r["frame_index"] for r in recs}) == [0, 1, 2, 3] and all(0 <= r["iou"] <= 1 for r in recs)

"""HQ-SAM from its .pth is compared like any model: in the studio's Engine, the dataset evaluation and the CKA
analysis (the tiny random-weight official model of hq_builders, written as sam_hq_*.pth)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from backend.analysis.layer_shift import AnalysisConfig, paired_layer_similarity
from backend.api import Engine, EngineConfig
from backend.data import open_dataset
from backend.data.synthetic.generate import generate
from backend.evaluation.__main__ import run
from backend.models.loading import load_model
from backend.models.prompt import Prompt
from tests.backend.models.hq_builders import TINY_HQ, build_official_hq


@pytest.fixture(scope="module")
def pth(tmp_path_factory):
    torch.set_num_threads(1)
    path = tmp_path_factory.mktemp("hq") / "sam_hq_vit_tiny_test.pth"
    torch.save(build_official_hq(**TINY_HQ).state_dict(), path)
    return path


@pytest.fixture(scope="module")
def tabletop(tmp_path_factory):
    return generate("tabletop", 2, tmp_path_factory.mktemp("synth") / "tabletop", seed=3, width=160, height=120)


def test_engine_and_evaluation_run_hq_sam(pth, tabletop, tmp_path):
    out = tmp_path / "ev"
    assert run(["--model", str(pth), "--dataset", str(tabletop), "--split", "all", "--prompt", "box",
                "--out", str(out)]) == 0
    recs = [json.loads(line) for line in (out / "instances.jsonl").read_text().splitlines()]
    scored = [r for r in recs if not r.get("empty")]
    assert scored and all(0.0 <= r["iou"] <= 1.0 for r in scored) and {r["model"] for r in scored} == {str(pth)}
    frame = next(f for f in open_dataset(tabletop) if (f.instances > 0).any())
    engine = Engine(EngineConfig(data_root=tabletop.parent, workspace=tmp_path / "ws", disk_cache=False,
                                 models=(str(pth),)))
    try:
        inst = int(np.unique(frame.instances[frame.instances > 0])[0])
        ys, xs = np.nonzero(frame.instances == inst)
        got = engine.segment(frame, Prompt(points=np.array([[xs[0], ys[0]]]), labels=np.ones(1, np.int64)),
                             models=[str(pth)])[str(pth)]
        assert got.masks.shape[1:] == frame.rgb.shape[:2] and np.isfinite(got.scores).all()
    finally:
        engine.close()


def test_paired_cka_of_hq_sam_with_itself_is_one_per_block(pth, tabletop):
    handle = load_model(pth)
    report = paired_layer_similarity(handle, handle, tabletop, config=AnalysisConfig(
        measure="paired", n_images=2, seeds=(1,), tokens_per_image=16))
    assert len(report.values) == TINY_HQ["depth"]
    assert report.values == pytest.approx([1.0] * TINY_HQ["depth"], abs=1e-6)

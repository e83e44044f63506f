"""CKA, rank plans and LoRA on SAM 2's Hiera (random-weight `sam2-toy`): blocks of different widths and token grids
per stage, the report and plot grouped by stage, adapters on the blocks' attention only, exact parameter counts,
and the CLIs end to end (a CKA report; a 2-step LoRA fine-tune that is then loaded as a run)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from backend.analysis.__main__ import run as analysis_cli
from backend.analysis.allocation import layer_shapes, lora_params
from backend.analysis.layer_shift import analyze_layers
from backend.analysis.plot import ascii_plot, save_png, stage_groups
from backend.analysis.report import LayerSimilarityReport
from backend.analysis.taps import block_shapes, find_vision_encoder
from backend.models.adapter_config import AdapterConfig
from backend.models.adapters import apply_method, trainable_breakdown
from backend.models.loading import load_model
from backend.models.registry import MODELS, build_model
from backend.models.targets import hiera_target_shapes
from tests.backend.analysis.test_cli import _png_folder
from tests.backend.models.sam_builders import make_frame
from tests.helpers import block_output_shapes

torch.set_num_threads(1)
TOY = MODELS["sam2-toy"].sam2


def test_block_shapes_follow_the_stages():
    enc = find_vision_encoder(build_model("sam2-toy"))
    shapes = block_shapes(enc)
    assert [(s.width, s.grid, s.stage) for s in shapes] == [(16, 64, 0), (32, 32, 1), (64, 16, 2), (64, 16, 2),
                                                            (128, 8, 3)]
    # the hooks see exactly these shapes
    assert block_output_shapes((enc, enc.backbone.blocks)) == [(s.grid, s.grid, s.width) for s in shapes]


@pytest.mark.slow
def test_domain_and_paired_reports_per_block_grouped_by_stage(tmp_path):
    model = load_model("random:sam2-toy")
    src = [make_frame(72, 96, seed=i) for i in range(6)]
    tgt = [make_frame(72, 96, seed=50 + i) for i in range(6)]
    rep = analyze_layers(model, src, tgt, n_images=3, seeds=2, tokens_per_image=40)
    assert len(rep.layers) == 5 and all(0 <= ls.value <= 1 + 1e-9 for ls in rep.layers)
    assert rep.config["block_widths"] == [16, 32, 64, 64, 128] and rep.config["block_stages"] == [0, 1, 2, 2, 3]
    # 40 tokens kept per image on every grid except the last (8 x 8 = 64 > 40 too): 2 x 3 images per seed
    assert [ls.n_tokens for ls in rep.layers] == [240] * 5
    paired = analyze_layers(model, src, measure="paired", other=load_model("random:sam2-toy", seed=1), n_images=3,
                            seeds=1)
    assert [ls.n_tokens for ls in paired.layers] == [3 * 64 * 64, 3 * 32 * 32, 3 * 256, 3 * 256, 3 * 64]
    same = analyze_layers(model, src, measure="paired", other=model, n_images=3, seeds=1)
    np.testing.assert_allclose(same.values, 1.0, atol=1e-6)  # CKA(X, X) = 1 on every block shape
    again = LayerSimilarityReport.from_dict(json.loads(json.dumps(rep.to_dict())))
    groups = stage_groups(again)
    assert [(a, b) for a, b, _ in groups] == [(0, 0), (1, 1), (2, 3), (4, 4)]
    assert groups[2][2] == "stage 3: width 64, 16x16 tokens"
    text = ascii_plot([again])
    assert text.index("-- stage 3: width 64") < text.index("  2 |") < text.index("-- stage 4")
    assert save_png([again], tmp_path / "hiera.png").read_bytes()[:4] == b"\x89PNG"


def test_lora_lands_on_block_attention_only_with_exact_counts():
    base = build_model("sam2-toy")
    shapes = layer_shapes(base)
    assert shapes == hiera_target_shapes(TOY)  # read off the modules == computed from the sizes
    assert shapes[1] == {"attn.qkv": (16, 96), "attn.proj": (32, 32)}  # a stage's first block widens
    ranks = {0: 4, 1: 2, 2: 2, 3: 1, 4: 8}
    adapted = apply_method(base, AdapterConfig(method="repsam", rank=2, ranks=ranks, train_decoder=False),
                           total_steps=2, seed=0)
    lora = [n for n, _ in adapted.named_modules() if n.endswith(".lora_A.default")]
    assert len(lora) == 10 and all(".attn.qkv." in n or ".attn.proj." in n for n in lora)
    assert not any(n.endswith("blocks.1.proj.lora_A.default") for n in lora)  # the stage transition's bare proj
    assert trainable_breakdown(adapted)["encoder"] == sum(lora_params(shapes, ranks).values())


@pytest.mark.slow
def test_cka_cli_and_a_two_step_lora_finetune_end_to_end(tmp_path, capsys):
    from backend.models.predictor import SamPredictor
    from backend.models.prompt import Prompt
    from backend.training.__main__ import main as train_cli

    src, tgt = _png_folder(tmp_path / "src", 4, (0, 0, 0)), _png_folder(tmp_path / "tgt", 4, (0, 60, 190))
    assert analysis_cli(["--model", "random:sam2-toy", "--source", str(src), "--target", str(tgt), "--seeds", "2",
                         "--n-images", "2", "--tokens-per-image", "16", "--out", str(tmp_path / "cka"),
                         "--no-progress"]) == 0
    (path,) = (tmp_path / "cka").glob("*.json")
    assert len(LayerSimilarityReport.load(path).layers) == 5
    assert "stage 1: width 16" in capsys.readouterr().out
    assert train_cli(["--dataset", "toy:2", "--method", "lora", "--rank", "2", "--steps", "2", "--weights", "random",
                      "--model", "sam2-toy", "--workspace", str(tmp_path), "--run-name", "s2", "--batch-images", "1",
                      "--max-val-frames", "1", "--no-progress", "--threads", "1"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["steps"] == 2 and out["trainable"]["encoder"] == sum(
        lora_params(hiera_target_shapes(TOY), {i: 2 for i in range(5)}).values())
    handle = load_model(tmp_path / "runs" / "s2")
    pred = SamPredictor(handle)
    pred.set_image(make_frame(72, 96, seed=3))
    assert pred.predict(Prompt.point(40, 30)).masks.shape == (3, 72, 96)


@pytest.mark.slow
def test_a_cka_report_and_a_lora_finetune_of_sam2_run_as_jobs(tmp_path):
    """The same two runs as the CLIs above, submitted through the Engine to a real worker process (the studio's
    path): the report lands in the workspace grouped by stage, the run folder loads as a model."""
    from backend.api import Engine, EngineConfig

    data = tmp_path / "data"
    _png_folder(data / "src", 4, (0, 0, 0))
    _png_folder(data / "tgt", 4, (0, 60, 190))
    eng = Engine(EngineConfig(data_root=data, workspace=tmp_path / "ws", models=("random:sam-tiny",)))
    try:
        cka = eng.submit_job("cka", {"model": "random:sam2-toy", "source": "src", "target": "tgt", "n_images": 2,
                                     "seeds": 2, "name": "hiera"})
        ft = eng.submit_job("finetune", {"model": "sam2-toy", "weights": "random", "dataset": "toy:2",
                                         "steps": 2, "batch_images": 1, "max_val_frames": 1, "run_name": "s2job",
                                         "adapter": {"method": "lora", "rank": 2}})
        eng.start_worker()
        for jid in (cka, ft):
            st = eng.queue.wait(jid, timeout=300)
            assert st.state.value == "succeeded", "\n".join(eng.job_log(jid))
        report = LayerSimilarityReport.load(tmp_path / "ws" / "analysis" / "hiera.json")
        assert len(report.layers) == 5 and report.config["block_stages"] == sorted(report.config["block_stages"])
        handle = load_model(tmp_path / "ws" / "runs" / "s2job")
        assert handle.spec.family == "sam2"
    finally:
        eng.close()

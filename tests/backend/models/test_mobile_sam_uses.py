"""MobileSAM is compared like any model: from its .pt (MobileSAM's own code, random weights) in the studio's Engine
beside a SAM and in the dataset evaluation; CKA, rank plans and LoRA on its TinyViT's attention blocks (the
random `mobile-sam-toy`), the ViT-only adapters refused with a reason."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from backend.analysis.allocation import _shapes_from_name, layer_shapes, lora_params
from backend.analysis.layer_shift import analyze_layers
from backend.analysis.plot import ascii_plot, stage_groups
from backend.analysis.taps import block_shapes, find_vision_encoder
from backend.errors import CheckpointError, ConfigError
from backend.models.adapter_config import AdapterConfig
from backend.models.adapters import apply_method, trainable_breakdown
from backend.models.loading import load_model
from backend.models.registry import MODELS, build_model
from tests.backend.models.sam_builders import make_frame
from tests.helpers import block_output_shapes

torch.set_num_threads(1)
TOY = MODELS["mobile-sam-toy"].tinyvit


@pytest.fixture(scope="module")
def pt(tmp_path_factory):
    from tests.backend.models.mobile_sam_builders import build_official_mobile_sam

    path = tmp_path_factory.mktemp("mobile_sam") / "mobile_sam.pt"
    torch.save(build_official_mobile_sam(seed=0).state_dict(), path)
    return path


@pytest.mark.slow  # the published size at 1024 px: ~5 s per embedding on a shared CPU
def test_engine_and_evaluation_run_mobile_sam_from_its_pt(pt, tmp_path):
    from backend.data.synthetic.generate import generate
    from tests.helpers import checkpoint_runs_everywhere

    tabletop = generate("tabletop", 2, tmp_path / "synth" / "tabletop", seed=3, width=160, height=120)
    checkpoint_runs_everywhere(pt, tabletop, tmp_path, beside=("random:sam-tiny",), listed=True)


def test_the_blocks_tapped_are_the_attention_blocks_on_their_own_grids():
    enc = find_vision_encoder(build_model("mobile-sam-toy"))
    shapes = block_shapes(enc)
    # stage 1 (MBConv, no attention) is not tapped; stages 2-4 at 256 px: 32, 16, 16 tokens a side
    assert [(s.width, s.grid, s.stage) for s in shapes] == [(32, 32, 1), (48, 16, 2), (48, 16, 2), (64, 16, 3)]
    assert block_output_shapes((enc, enc.backbone.blocks)) == [(s.grid ** 2, s.width) for s in shapes]
    published = block_shapes(find_vision_encoder(build_model("mobile-sam", device="meta")))
    assert [(s.width, s.grid) for s in published] == [(128, 128)] * 2 + [(160, 64)] * 6 + [(320, 64)] * 2


def test_domain_and_paired_reports_on_the_toy_group_blocks_by_stage():
    model = load_model("random:mobile-sam-toy")
    src = [make_frame(72, 96, seed=i) for i in range(4)]
    tgt = [make_frame(72, 96, seed=50 + i) for i in range(4)]
    rep = analyze_layers(model, src, tgt, n_images=2, seeds=2, tokens_per_image=30)
    assert len(rep.layers) == 4 and all(0 <= ls.value <= 1 + 1e-9 for ls in rep.layers)
    assert rep.config["block_widths"] == [32, 48, 48, 64] and rep.config["block_stages"] == [1, 2, 2, 3]
    assert [ls.n_tokens for ls in rep.layers] == [2 * 2 * 30] * 4
    same = analyze_layers(model, src, measure="paired", other=model, n_images=2, seeds=1)
    np.testing.assert_allclose(same.values, 1.0, atol=1e-6)
    # 72 x 96 -> 192 x 256 in the 256 px input: the padding's rows are not valid tokens (24 of 32, 12 of 16)
    assert [ls.n_tokens for ls in same.layers] == [2 * 24 * 32, 2 * 12 * 16, 2 * 12 * 16, 2 * 12 * 16]
    assert [(a, b) for a, b, _ in stage_groups(rep)] == [(0, 0), (1, 2), (3, 3)]
    assert "stage 3: width 48, 16x16 tokens" in ascii_plot([rep])


def test_lora_lands_on_the_attention_blocks_with_exact_counts():
    base = build_model("mobile-sam-toy")
    shapes = layer_shapes(base)
    assert shapes == _shapes_from_name("mobile-sam-toy")  # read off the modules == computed from the sizes
    assert shapes[1] == {"attn.qkv": (48, 144), "attn.proj": (48, 48)}
    ranks = {0: 4, 1: 2, 2: 1, 3: 8}
    adapted = apply_method(base, AdapterConfig(method="repsam", rank=2, ranks=ranks, train_decoder=False),
                           total_steps=2, seed=0)
    lora = [n for n, _ in adapted.named_modules() if n.endswith(".lora_A.default")]
    assert len(lora) == 8 and all(".backbone.blocks." in n and (".attn.qkv." in n or ".attn.proj." in n) for n in lora)
    assert not any("conv_blocks" in n or "merges" in n for n in lora)  # the conv stage and the mergings stay frozen
    assert trainable_breakdown(adapted)["encoder"] == sum(lora_params(shapes, ranks).values())


@pytest.mark.parametrize("method", ["bottleneck-adapter", "sam-adapter-chen"])
def test_vit_only_adapters_are_refused_on_mobile_sam(method):
    with pytest.raises(ConfigError, match="plain ViT blocks, which mobile-sam-toy does not have"):
        apply_method(build_model("mobile-sam-toy"), AdapterConfig(method=method), total_steps=2, seed=0)


def test_another_input_size_is_refused():
    from backend.models.resize import at_input_size

    with pytest.raises(CheckpointError, match="MobileSAM runs at its own 256 px"):
        at_input_size(build_model("mobile-sam-toy"), 512)


@pytest.mark.slow
def test_cka_cli_and_a_two_step_lora_finetune_end_to_end(tmp_path, capsys):
    from backend.analysis.__main__ import run as analysis_cli
    from backend.analysis.report import LayerSimilarityReport
    from backend.models.predictor import SamPredictor
    from backend.models.prompt import Prompt
    from backend.training.__main__ import main as train_cli
    from tests.backend.analysis.test_cli import _png_folder

    src, tgt = _png_folder(tmp_path / "src", 4, (0, 0, 0)), _png_folder(tmp_path / "tgt", 4, (0, 60, 190))
    assert analysis_cli(["--model", "random:mobile-sam-toy", "--source", str(src), "--target", str(tgt), "--seeds",
                         "2", "--n-images", "2", "--tokens-per-image", "16", "--out", str(tmp_path / "cka"),
                         "--no-progress"]) == 0
    (path,) = (tmp_path / "cka").glob("*.json")
    assert len(LayerSimilarityReport.load(path).layers) == 4
    assert "stage 2: width 32" in capsys.readouterr().out
    assert train_cli(["--dataset", "toy:2", "--method", "lora", "--rank", "2", "--steps", "2", "--weights", "random",
                      "--model", "mobile-sam-toy", "--workspace", str(tmp_path), "--run-name", "m", "--batch-images",
                      "1", "--max-val-frames", "1", "--no-progress", "--threads", "1"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["steps"] == 2 and out["trainable"]["encoder"] == sum(
        lora_params(_shapes_from_name("mobile-sam-toy"), {i: 2 for i in range(4)}).values())
    pred = SamPredictor(load_model(tmp_path / "runs" / "m"))
    pred.set_image(make_frame(72, 96, seed=3))
    assert pred.predict(Prompt.point(40, 30)).masks.shape == (3, 72, 96)


def test_an_embedding_transform_applies_to_mobile_sams_plain_embedding():
    """MobileSAM's embedding is SAM's (nothing packed into it): depth fusion and other transforms take it."""
    from backend.models.predictor import SamPredictor
    from backend.models.prompt import Prompt

    handle = load_model("random:mobile-sam-toy")
    frame = make_frame(72, 96, seed=1)
    plain, scaled = SamPredictor(handle), SamPredictor(handle, embedding_transform=lambda e, f: 2.0 * e)
    plain.set_image(frame), scaled.set_image(frame)
    a, b = plain.predict(Prompt.point(40, 30)), scaled.predict(Prompt.point(40, 30))
    assert handle.embedding_channels == handle.output_channels == 32
    assert not np.allclose(a.low_res_logits, b.low_res_logits)

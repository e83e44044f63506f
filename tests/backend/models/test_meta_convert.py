"""Meta's SAM layout -> transformers SamModel: keys, shapes, architecture inference, and matching outputs."""

from __future__ import annotations

import pytest
import torch
from transformers import SamModel

from backend.errors import CheckpointError
from backend.models.hq_sam import hq_architecture
from backend.models.sam2_convert import sam2_architecture
from backend.models.meta_convert import convert_meta_state_dict, infer_architecture, is_meta_layout
from backend.models.mobile_sam_convert import mobile_sam_architecture
from backend.models.registry import MODELS, build_model
from tests.backend.models.sam_builders import TINY_META, build_meta_sam


def _converted(meta_sam) -> SamModel:
    state = convert_meta_state_dict(meta_sam.state_dict())
    arch = infer_architecture(state)
    model = SamModel(arch.config).eval()
    model.load_state_dict(state, strict=True)
    return model


def test_converted_keys_and_shapes_match_samodel_exactly(meta_sam):
    meta = meta_sam.state_dict()
    assert is_meta_layout(meta)
    state = convert_meta_state_dict(meta)
    arch = infer_architecture(state)
    own = SamModel(arch.config).state_dict()
    assert set(state) == set(own)
    assert {k: tuple(v.shape) for k, v in state.items()} == {k: tuple(v.shape) for k, v in own.items()}
    assert arch.registry_name is None and arch.spec.name == "custom"
    s = arch.spec
    assert (s.hidden, s.blocks, s.heads, s.global_attn, s.image_size, s.patch, s.window, s.out_channels) == (
        TINY_META["embed"], TINY_META["depth"], TINY_META["heads"], TINY_META["global_attn"], TINY_META["image"],
        TINY_META["patch"], TINY_META["window"], TINY_META["out"])
    assert "pixel_mean" not in state and not is_meta_layout(state)


def test_image_embeddings_match_meta(meta_sam):
    model = _converted(meta_sam)
    x = torch.randn(1, 3, TINY_META["image"], TINY_META["image"], generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        ref = meta_sam.image_encoder(x)
        got = model.get_image_embeddings(x)
    assert ref.abs().mean() > 1e-2  # not a degenerate (all-zero) comparison
    torch.testing.assert_close(got, ref, atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize("multimask", [True, False])
@pytest.mark.parametrize("kind", ["points", "box", "points+box", "points+mask"])
def test_masks_and_scores_match_meta_for_same_prompts(meta_sam, kind, multimask):
    model = _converted(meta_sam)
    g = torch.Generator().manual_seed(5)
    x = torch.randn(1, 3, TINY_META["image"], TINY_META["image"], generator=g)
    pts = torch.tensor([[[20.0, 30.0], [90.0, 64.5], [5.0, 110.0]]])
    labels = torch.tensor([[1, 0, 1]])
    box = torch.tensor([[10.0, 12.0, 100.0, 90.0]])
    low = 4 * TINY_META["image"] // TINY_META["patch"]
    mask = torch.randn(1, 1, low, low, generator=g)
    use_pts, use_box, use_mask = "points" in kind, "box" in kind, "mask" in kind
    with torch.no_grad():
        emb = meta_sam.image_encoder(x)
        sparse, dense = meta_sam.prompt_encoder(points=(pts, labels) if use_pts else None,
                                                boxes=box if use_box else None, masks=mask if use_mask else None)
        ref_masks, ref_iou = meta_sam.mask_decoder(image_embeddings=emb, image_pe=meta_sam.prompt_encoder.get_dense_pe(),
                                                   sparse_prompt_embeddings=sparse, dense_prompt_embeddings=dense,
                                                   multimask_output=multimask)
        kw = {}
        if use_pts:
            kw.update(input_points=pts[:, None], input_labels=labels[:, None])
        if use_box:
            kw["input_boxes"] = box[:, None]
        if use_mask:
            kw["input_masks"] = mask
        out = model(image_embeddings=model.get_image_embeddings(x), multimask_output=multimask, **kw)
    assert out.pred_masks.shape == (1, 1, 3 if multimask else 1, low, low)
    torch.testing.assert_close(out.pred_masks[:, 0], ref_masks, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(out.iou_scores[:, 0], ref_iou, atol=1e-4, rtol=1e-4)
    assert ref_masks.std() > 1e-3


@pytest.mark.parametrize("name, embed, depth, heads, global_attn", [
    ("sam-vit-b", 768, 12, 12, (2, 5, 8, 11)),
    ("sam-vit-l", 1024, 24, 16, (5, 11, 17, 23)),
    ("sam-vit-h", 1280, 32, 16, (7, 15, 23, 31)),
])
def test_meta_checkpoint_layout_of_each_size_is_recognised_on_meta_device(name, embed, depth, heads, global_attn):
    parts = build_meta_sam(embed=embed, depth=depth, heads=heads, image=1024, patch=16, window=14, out=256,
                           global_attn=global_attn, device="meta")
    meta = {f"{p}.{k}": v for p, mod in parts.items() for k, v in mod.state_dict().items()}
    assert all(v.is_meta for v in meta.values())  # nothing allocated
    arch = infer_architecture(convert_meta_state_dict(meta))
    assert arch.registry_name == name and arch.spec == MODELS[name]


def test_vit_h_structure_on_meta_device():
    model = build_model("sam-vit-h", device="meta")
    enc = model.vision_encoder
    assert len(enc.layers) == 32 and model.config.vision_config.hidden_size == 1280
    assert [i for i, layer in enumerate(enc.layers) if layer.window_size == 0] == [7, 15, 23, 31]
    assert all(layer.window_size == 14 for i, layer in enumerate(enc.layers) if i not in (7, 15, 23, 31))
    n = sum(p.numel() for p in enc.parameters())
    assert 630e6 < n < 645e6, n  # ~637M encoder parameters
    assert all(p.is_meta for p in model.parameters())
    assert infer_architecture(model.state_dict()).registry_name == "sam-vit-h"


def test_every_registered_size_infers_itself():
    for name, spec in MODELS.items():
        state = build_model(name, device="meta").state_dict()
        arch = hq_architecture(state) if spec.family == "sam-hq" else sam2_architecture(state) \
            if spec.family == "sam2" else mobile_sam_architecture(state) if spec.family == "mobile-sam" \
            else infer_architecture(state)
        assert arch.registry_name == name


def test_incomplete_state_dicts_are_rejected_with_the_missing_tensor(meta_sam):
    state = convert_meta_state_dict(meta_sam.state_dict())
    del state["vision_encoder.neck.conv1.weight"]
    with pytest.raises(CheckpointError, match="neck.conv1.weight"):
        infer_architecture(state)
    with pytest.raises(CheckpointError, match="image_encoder"):
        convert_meta_state_dict({"foo.weight": torch.zeros(1)})

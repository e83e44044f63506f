"""The exported model in the torch-free runtime gives the torch predictor's masks (IoU >= 0.999) on demo frames:
sam-tiny zero-shot, each shipped adapter (LoRA, RepSAM on RGB, RepSAM with depth fusion), and a random ViT-B."""

from __future__ import annotations

import numpy as np
import pytest

from backend.export.exporter import export_handle
from backend.export.runtime import OnnxPredictor
from backend.models.loading import load_model
from backend.models.predictor import SamPredictor
from backend.models.prompt import Prompt, farthest_interior_point

pytestmark = pytest.mark.slow  # an ONNX trace of the encoder and two embeddings per model


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two bool masks; two empty masks agree (1.0)."""
    union = int((a | b).sum())
    return 1.0 if union == 0 else int((a & b).sum()) / union


def prompts_of(frame, limit: int = 6) -> list[Prompt]:
    """Per instance (largest first): its interior point; the point, a negative point and its box."""
    ids, counts = np.unique(frame.instances[frame.instances > 0], return_counts=True)
    out = []
    for k in ids[np.argsort(-counts)][:limit]:
        m = frame.instances == k
        x, y = farthest_interior_point(m)
        ys, xs = np.nonzero(m)
        box = np.array([xs.min(), ys.min(), xs.max(), ys.max()], np.float64)
        neg = np.array([min(xs.max() + 3, m.shape[1] - 1), min(ys.max() + 3, m.shape[0] - 1)], np.float64)
        out += [Prompt.point(x, y), Prompt(points=np.array([[x, y], neg]), labels=np.array([1, 0]), box=box)]
    return out


def assert_same_masks(torch_pred: SamPredictor, onnx_pred: OnnxPredictor, frames, *, limit: int = 3) -> int:
    """Every prompt's masks agree: multimask with the model's upscale, then one refinement step fed the previous
    low-res logits (single mask, bilinear). Returns how many prompts were compared."""
    n = 0
    for f in frames:
        torch_pred.set_image(f)
        onnx_pred.set_image(f)
        for p in prompts_of(f, limit):
            a, b = torch_pred.predict(p), onnx_pred.predict(p)
            assert a.upscale == b.upscale and a.masks.shape == b.masks.shape
            ious = [mask_iou(a.masks[k], b.masks[k]) for k in range(a.k)]
            assert min(ious) >= 0.999, (p, ious)
            np.testing.assert_allclose(b.scores, a.scores, atol=1e-3)
            a2 = torch_pred.predict(p.with_mask(a.low_res_logits[a.best]), multimask=False, refine=False)
            b2 = onnx_pred.predict(p.with_mask(b.low_res_logits[b.best]), multimask=False, refine=False)
            assert b2.k == 1 and mask_iou(a2.masks[0], b2.masks[0]) >= 0.999
            n += 1
    return n


@pytest.mark.parametrize("name", ["zero-shot", "lora", "repsam-rgb", "repsam"])
def test_exported_sam_tiny_and_shipped_adapters_match_the_torch_predictor(name, shipped_handle, exports, demo_frames):
    out = exports(name)
    adapter = None if name == "zero-shot" else name
    fusion = name if name in shipped_handle.fusions else None
    tp = SamPredictor(shipped_handle, adapter=adapter, embedding_transform=fusion)
    op = OnnxPredictor(out, threads=1)
    assert op.needs_depth == (fusion is not None)
    assert assert_same_masks(tp, op, demo_frames) >= 4
    np.testing.assert_allclose(op.image_embedding, tp.image_embedding.numpy(), atol=2e-3)


def test_a_real_size_random_vit_b_exports_with_parity(tmp_path, demo_frames):
    """ViT-B at 1024 px (random weights): one frame, a few prompts (each embedding is ~20 s on 2 cores)."""
    handle = load_model("random:sam-vit-b")  # one random init serves both sides
    res = export_handle(handle, tmp_path / "vitb", check_encoder=False)
    assert res.card["model"]["kind"] == "random" and res.card["adapter"] is None
    tp = SamPredictor(handle)
    op = OnnxPredictor(res.out)
    assert op.image_size == 1024 and op.low_res_size == 256
    assert assert_same_masks(tp, op, demo_frames[:1], limit=2) >= 2

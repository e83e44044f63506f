"""sam-tiny pretraining: the loss reaches every part of the model, runs resume, shipped weights are written."""

import json

import numpy as np
import pytest
import torch

from backend.models.embedded import card_path, embedded_metrics, save_embedded, weights_path
from backend.models.prompt import farthest_interior_point
from backend.models.registry import FOURIER_SCALE, build_model, model_spec
from backend.training.pretrain import (
    PretrainConfig,
    checkpoint_schedule,
    default_render_sides,
    input_masks,
    iou_head_grad_scale,
    make_sample,
    merge_curves,
    pretrain,
    training_loss,
)
from backend.training.pretrain.evaluate import prompt_overlap
from backend.training.schedule import lr_at

PX = 128  # the input side the loop tests train at (sam-tiny's own is 384: 9x fewer tokens; PretrainConfig.image_size)


def _small(model):
    from backend.models.resize import at_input_size

    return at_input_size(model, PX).train()


def test_config_json_round_trip_and_validation():
    cfg = PretrainConfig(steps=7, lr=1e-3)
    assert PretrainConfig.from_json(cfg.to_json()) == cfg
    with pytest.raises(ValueError, match="prompts_per_image"):
        PretrainConfig(prompts_per_image=3)
    with pytest.raises(ValueError, match="render_sides"):
        PretrainConfig(render_sides=(64, 640))  # below sam-tiny's input side
    with pytest.raises(ValueError, match="select_on"):
        PretrainConfig(select_on="loss")
    with pytest.raises(ValueError, match="warmup"):
        PretrainConfig(warmup=-1)
    with pytest.raises(ValueError, match="image_size"):
        PretrainConfig(image_size=100)  # not a multiple of the patch
    assert PretrainConfig(image_size=128).render_sides[0] == 128  # the render sides follow the trained side


def test_default_render_sides_follow_the_model_input():
    size = model_spec("sam-tiny").image_size
    assert PretrainConfig().render_sides == default_render_sides(size)
    assert PretrainConfig().render_sides[0] == size
    assert default_render_sides(320) == (320, 384, 512, 640)
    assert default_render_sides(384) == (384, 512, 640)
    assert default_render_sides(1024) == (1024,)
    assert PretrainConfig(render_sides=(640,)).render_sides == (640,)  # an explicit choice is kept


def test_input_masks_area_resize_drops_vanishing_instances():
    inst = np.zeros((480, 640), np.int32)
    inst[0:240, 0:320] = 1  # a quarter of the frame -> 48 x 64 at 128 px
    inst[400, 600] = 2  # one camera pixel: 1/25 of an input pixel, ill-posed as a prompt
    masks, kept = input_masks(inst, np.array([1, 2]), (96, 128), 128)
    assert kept.tolist() == [1] and masks.shape == (1, 128, 128)
    assert masks[0].sum() == 48 * 64 and masks[0, :48, :64].all() and not masks[0, 96:].any()


def test_camera_sized_render_is_resized_like_a_frame():
    s = make_sample(np.random.default_rng(5), 128, 6, 1.0, deterministic=True, render_wh=(640, 480))
    assert s["image"].shape == (3, 128, 128)
    assert s["valid"].any() and not s["masks"][:, 96:].any()  # 640x480 -> 128x96, padding below
    assert float(s["image"][:, 96:].abs().sum()) == 0.0
    for m, p, v in zip(s["masks"], s["points"], s["valid"]):
        if v:
            x, y = p.long().tolist()
            assert m[y, x]
    rng = np.random.default_rng(6)
    for _ in range(4):  # training renders at random sizes all land in the 128 px input
        t = make_sample(rng, 128, 4, 1.0, render_sides=(256, 640))
        for m, p, v in zip(t["masks"], t["points"], t["valid"]):
            if v:
                x, y = p.long().tolist()
                assert m[y, x]


def test_loss_gradient_reaches_encoder_stem_and_decoder():
    torch.manual_seed(0)
    model = _small(build_model("sam-tiny"))
    rng = np.random.default_rng(0)
    samples = [make_sample(rng, PX, 4, 0.5) for _ in range(2)]
    batch = {k: torch.stack([s[k] for s in samples]) for k in samples[0]}
    loss, stats = training_loss(model, batch, PretrainConfig(batch_images=2, prompts_per_image=4,
                                                             correction_prob=1.0), rng)
    loss.backward()
    for name in ("vision_encoder.patch_embed.projection.0.weight", "vision_encoder.layers.0.attn.qkv.weight",
                 "vision_encoder.layers.11.mlp.lin2.weight", "mask_decoder.iou_prediction_head.proj_out.weight"):
        g = dict(model.named_parameters())[name].grad
        assert g is not None and float(g.abs().sum()) > 0, name
    assert {"loss_points", "loss_boxes", "loss_correction"} <= set(stats)


def test_samples_hold_prompts_inside_their_masks():
    s = make_sample(np.random.default_rng(3), 128, 6, 1.0, deterministic=True)
    for m, p, b, v in zip(s["masks"], s["points"], s["boxes"], s["valid"]):
        if not v:
            continue
        x, y = p.long().tolist()
        assert m[y, x]
        ys, xs = np.nonzero(m.numpy())
        assert b.tolist() == [xs.min(), ys.min(), xs.max(), ys.max()]
    m = np.zeros((9, 9), bool)
    m[1:8, 1:8] = True  # 7x7 square: the unique farthest pixel is its centre
    assert farthest_interior_point(m).tolist() == [4, 4]


@pytest.mark.slow
def test_pretrain_writes_weights_and_resumes(tmp_path):
    from backend.models.state_dict import load_state_into

    cfg = PretrainConfig(batch_images=1, prompts_per_image=2, eval_every=2, ckpt_every=1, eval_images=2,
                         steps=100, warmup=2, image_size=PX)
    out = pretrain(cfg, workspace=tmp_path / "ws", max_steps=2, progress=False, weights_root=tmp_path / "w")
    assert out["step"] == 2
    card = embedded_metrics(root=tmp_path / "w")
    assert card["step"] == 2 and 0 <= card["metrics"]["point_miou"] <= 1
    assert (tmp_path / "ws" / "pretrain" / "sam-tiny" / "checkpoint.pt").exists()
    assert card["curve"][-1]["input_px"] == PX  # evaluated at the side it trained at
    # the shipped file is at the registry's side whatever the run trained at: it loads into a plain sam-tiny
    shipped = build_model("sam-tiny")
    load_state_into(shipped, weights_path(root=tmp_path / "w"))
    assert shipped.vision_encoder.pos_embed.shape[1] * model_spec("sam-tiny").patch == model_spec("sam-tiny").image_size
    # history the run does not measure itself (a change of input size) survives the next card it writes
    card = card | {"input_resized": [{"step": 1, "from_px": 128, "to_px": 192}], "metrics": {"camera_point_miou": -1.0}}
    card_path(root=tmp_path / "w").write_text(json.dumps(card))
    again = pretrain(cfg, workspace=tmp_path / "ws", max_steps=1, progress=False, weights_root=tmp_path / "w")
    assert again["step"] == 3  # resumed from the local checkpoint, not from 0
    card = embedded_metrics(root=tmp_path / "w")
    assert card["step"] == 3 and card["input_resized"] == [{"step": 1, "from_px": 128, "to_px": 192}]


def test_rewarm_starts_a_new_cycle_that_a_resume_continues(tmp_path):
    ws, root = tmp_path / "ws", tmp_path / "w"
    ckpt = ws / "pretrain" / "sam-tiny" / "checkpoint.pt"
    kw = dict(batch_images=1, prompts_per_image=2, eval_every=100, ckpt_every=1, eval_images=1, warmup=4,
              image_size=PX)
    pretrain(PretrainConfig(steps=3, **kw), workspace=ws, max_steps=3, progress=False, weights_root=root)

    def saved():
        ck = torch.load(ckpt, weights_only=True)
        return ck["step"], ck["lr_from"], ck["optimizer"]["param_groups"][0]["lr"]

    assert saved()[:2] == (3, 0)
    with pytest.raises(ValueError, match="--steps > 3"):
        pretrain(PretrainConfig(steps=3, **kw), workspace=ws, rewarm=True, progress=False, weights_root=root)
    cfg = PretrainConfig(steps=10, lr=1e-3, **kw)
    pretrain(cfg, workspace=ws, max_steps=1, rewarm=True, progress=False, weights_root=root)
    step, lr_from, lr = saved()
    assert (step, lr_from) == (4, 3) and lr == pytest.approx(1e-3 / 4)  # first warmup step of the new cycle
    assert checkpoint_schedule(ckpt) == {"steps": 10, "lr": 1e-3, "warmup": 4}
    pretrain(cfg, workspace=ws, max_steps=1, progress=False, weights_root=root)  # plain resume: same cycle
    step, lr_from, lr = saved()
    assert (step, lr_from) == (5, 3) and lr == pytest.approx(_lr(4, cfg, start=3)) and lr > 1e-3 / 4
    assert checkpoint_schedule(tmp_path / "none.pt") == {}


@pytest.mark.slow
def test_pretrain_keeps_shipped_weights_that_score_higher(tmp_path):
    """A run replaces the shipped file only when its held-out `select_on` metric beats the card's."""
    root = tmp_path / "w"
    save_embedded(build_model("sam-tiny"), {"model": "sam-tiny", "step": 5, "metrics": {"camera_point_miou": 1.01}},
                  root=root)
    before = weights_path(root=root).read_bytes()
    cfg = PretrainConfig(batch_images=1, prompts_per_image=2, eval_every=1, ckpt_every=1, eval_images=1,
                         steps=100, warmup=2, render_sides=(PX, PX + 64), image_size=PX)
    out = pretrain(cfg, workspace=tmp_path / "ws", max_steps=2, progress=False, weights_root=root)
    assert out["step"] == 7 and weights_path(root=root).read_bytes() == before
    card = embedded_metrics(root=root)
    assert card["step"] == 5 and card["metrics"] == {"camera_point_miou": 1.01}
    # the evaluations that lost are recorded in the card, once each, with their learning-rate cycle
    assert [e["step"] for e in card["not_kept"]] == [6, 7]
    assert card["not_kept"][-1]["camera_point_miou"] == out["curve"][-1]["camera_point_miou"]
    assert card["not_kept"][-1]["lr_cycle_to"] == 100 and card["not_kept"][-1]["warmup"] == 2
    assert {"point_miou", "camera_point_miou", "camera_box_miou"} <= set(out["curve"][-1])


def test_random_init_prompt_encoding_is_smooth_and_fixed():
    """transformers' std-64 Fourier init encodes neighbouring pixels as unrelated vectors; ours (Meta's std 1)
    keeps nearby points close and far points apart, and the matrix is not trained (a buffer in Meta's SAM)."""
    model = build_model("sam-tiny")
    pe = model.shared_image_embedding.positional_embedding
    assert not pe.requires_grad and float(pe.std()) == pytest.approx(FOURIER_SCALE, rel=0.2)
    pts = torch.tensor([[[[40.0, 40.0], [42.0, 40.0], [110.0, 90.0]]]])
    emb = model.shared_image_embedding(pts, (128, 128))[0, 0]
    near, far = (emb[0] - emb[1]).norm(), (emb[0] - emb[2]).norm()
    assert near < 0.25 * far
    with torch.no_grad():
        pe.mul_(64)  # what transformers' init gives sam-tiny
    emb = model.shared_image_embedding(pts, (128, 128))[0, 0]
    assert (emb[0] - emb[1]).norm() > 0.5 * (emb[0] - emb[2]).norm()


def _lr(step: int, cfg: PretrainConfig, *, start: int) -> float:
    return lr_at(step, lr=cfg.lr, warmup=cfg.warmup, total=cfg.steps, min_lr_ratio=cfg.min_lr_ratio, start=start)


def test_lr_schedule_restarts_at_the_stage():
    cfg = PretrainConfig(steps=1000, warmup=10, lr=1e-3, min_lr_ratio=0.1)
    assert _lr(500, cfg, start=500) == pytest.approx(1e-4)  # first warmup step of a stage at 500
    assert _lr(509, cfg, start=500) == pytest.approx(1e-3)  # peak at the end of the warmup
    assert _lr(510, cfg, start=500) == pytest.approx(1e-3)  # and the cosine starts from it, without a jump
    assert _lr(1000, cfg, start=500) == pytest.approx(1e-4)  # floor at the end of the schedule
    assert _lr(750, cfg, start=500) > _lr(900, cfg, start=500)


def test_iou_loss_gradient_into_the_trunk_is_scaled():
    torch.manual_seed(0)
    model = _small(build_model("sam-tiny"))
    emb = model.vision_encoder(pixel_values=torch.randn(1, 3, PX, PX))[0]
    pts, lab = torch.tensor([[[[30.0, 40.0]]]]), torch.ones(1, 1, 1, dtype=torch.long)

    def grads(factor: float) -> tuple[float, float]:
        model.zero_grad(set_to_none=True)
        with iou_head_grad_scale(model, factor):
            iou = model(image_embeddings=emb, input_points=pts, input_labels=lab, multimask_output=True).iou_scores
        iou.sum().backward(retain_graph=True)
        head = model.mask_decoder.iou_prediction_head.proj_out.weight.grad.abs().sum()
        trunk = model.mask_decoder.iou_token.weight.grad.abs().sum()
        return float(head), float(trunk)

    h1, t1 = grads(1.0)
    h01, t01 = grads(0.1)
    assert h1 > 0 and t1 > 0
    assert h01 == pytest.approx(h1, rel=1e-5)  # the head learns at full weight
    assert t01 == pytest.approx(0.1 * t1, rel=1e-4)  # the trunk sees a tenth
    assert not model.mask_decoder.iou_prediction_head._forward_pre_hooks  # the hook is removed afterwards


def test_prompt_overlap_tells_prompt_use_from_foreground():
    t = torch.zeros(3, 8, 8, dtype=torch.bool)
    t[0, :4, :4], t[1, 4:, 4:], t[2, :4, :4] = True, True, True  # prompts 0 and 2 target the same object
    fg = t[0] | t[1]
    assert prompt_overlap(t, t, torch.ones(3, dtype=torch.bool)) == [0.0, 0.0]  # pairs (0,1), (1,2)
    assert prompt_overlap(fg.expand(3, 8, 8), t, torch.ones(3, dtype=torch.bool)) == [1.0, 1.0]
    assert prompt_overlap(t, t, torch.tensor([True, False, False])) == []


def test_resumed_curve_keeps_the_cards_corrections():
    run = [{"step": 5, "point_miou": 0.1}, {"step": 10, "point_miou": 0.2}, {"step": 15, "point_miou": 0.3}]
    card = [{"step": 5, "point_miou": 0.1, "stage": "a"}, {"step": 10, "point_miou": 0.2, "stage": "b"}]
    out = merge_curves(run, card)
    assert [c.get("stage") for c in out] == ["a", "b", None]  # labels fixed in the card survive the resume
    assert [c["point_miou"] for c in out] == [0.1, 0.2, 0.3]  # the run's newer evaluations are kept
    # two evaluations at one step (the input size changed there): each keeps its own record
    run = [{"step": 5, "point_miou": 0.1}, {"step": 5, "point_miou": 0.4}, {"step": 8, "point_miou": 0.5}]
    card = [{"step": 5, "point_miou": 0.1, "input_px": 128}, {"step": 5, "point_miou": 0.4, "input_px": 192}]
    out = merge_curves(run, card)
    assert [(c["point_miou"], c.get("input_px")) for c in out] == [(0.1, 128), (0.4, 192), (0.5, None)]

"""Write backend/models/weights/MODEL_CARD.md from the weights' card JSON and bench/results/bench_sam_tiny.json.

    .venv/bin/python scripts/write_model_card.py

Every number in the card comes from those two files (the pretraining run's held-out evaluations and the
benchmark at 640x480); nothing is typed by hand.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from backend.models.embedded import WEIGHTS_DIR, card_path, input_changes  # noqa: E402
from backend.models.registry import MODELS  # noqa: E402
from backend.training.pretrain.card import (FIXED_FOURIER_STAGE, FOURIER_BUG_STAGE, INPUT_CHANGE_STAGE_PREFIX,  # noqa: E402
                                            MIXED_RENDER_STAGE_PREFIX)


def curve_input_px(card: dict) -> list[int]:
    """Input side (px) of each curve evaluation (`input_px`; evaluations before the field, all from runs at the
    registry's size, default to it: scripts/resize_embedded.py fills it in before it changes the size)."""
    return [int(c.get("input_px", MODELS["sam-tiny"].image_size)) for c in card.get("curve", [])]


def main() -> None:
    card = json.loads(card_path().read_text())
    bench_path = ROOT / "bench" / "results" / "bench_sam_tiny.json"
    bench = json.loads(bench_path.read_text()) if bench_path.exists() else None
    spec = MODELS["sam-tiny"]
    cfg = card["config"]
    curve = card.get("curve", [])
    lr_steps = [c["step"] for c in curve if "lr" in c]  # evaluations that recorded their LR
    m = card["metrics"]
    cam = "camera_point_miou" in m
    px = curve_input_px(card)
    S = spec.image_size
    shrink = 640 / S  # a 640x480 frame's scale-down per side at the input
    lines = [
        "# Model card: sam-tiny",
        "",
        "SAM's architecture (transformers `SamModel`: ViT image encoder, prompt encoder, two-way mask decoder) at laptop",
        "size, pretrained from scratch by this project on its synthetic natural-image domain. It is the embedded default",
        "of RepSAM Studio, so the whole pipeline (CKA analysis, rank allocation, fine-tuning, comparison) runs without a",
        "download. It is **not** Meta's SAM and is far weaker; use `--model /path/to/sam_vit_h_4b8939.pth` for real work.",
        "",
        "## Architecture",
        f"- encoder: {spec.blocks} blocks, width {spec.hidden}, {spec.heads} heads, windowed attention ({spec.window}) with "
        f"global attention in blocks {', '.join(str(i) for i in spec.global_attn)}; a 3-conv stem (stride 8) replaces "
        "the patch convolution",
        f"- input {spec.image_size} px (longest side; padded square), embedding {spec.out_channels} x {spec.grid} x "
        f"{spec.grid}, low-res masks {4 * spec.grid} x {4 * spec.grid}",
        "- file: `sam-tiny.safetensors` (float16), loaded by `backend.models.loading.load_model('sam-tiny')`",
        "",
        "## Training (the recipe, `python -m backend.training.pretrain`)",
        f"- data: `natural` synthetic domain generated on the fly (seed {cfg['seed']}), curriculum from 1-4 objects to "
        f"cluttered scenes over {cfg['curriculum_steps']} steps"
        + (f"; each image rendered with its longest side drawn from {', '.join(map(str, cfg['render_sides']))} px and "
           "resized to the input as a camera frame is" if "render_sides" in cfg else ""),
        f"- {cfg['batch_images']} images x {cfg['prompts_per_image']} prompts per step (half single points with the "
        f"3-mask min-loss, half jittered boxes), IoU-head MSE weight {cfg['iou_loss_weight']}, a corrective-click round "
        f"with mask feedback in {int(100 * cfg['correction_prob'])} % of steps",
        f"- AdamW, weight decay {cfg['weight_decay']}, in learning-rate cycles of {cfg['warmup']} warmup steps then "
        f"cosine to {cfg['min_lr_ratio']} x the peak; the current cycle "
        + (f"started at step {card['lr_cycle_from']} (`--rewarm`), peak {cfg['lr']}, ending at step {cfg['steps']}"
           if "lr_cycle_from" in card else f"peaks at {cfg['lr']} and ends at step {cfg['steps']}")
        + "; earlier cycles restarted at the stage changes of the learning curve below"
        + (f" (its LR column is recorded from step {lr_steps[0]} on)" if lr_steps else "")
        + f"; this file is from step **{card['step']}**",
        "",
        "## Measured",
        f"Held-out natural images during training (seed {card['eval']['seed']}, {card['eval']['images']} images at "
        f"{card['eval']['resolution']} px, farthest-interior point / tight box):",
        "",
        "| rendered at | point mIoU (IoU-head choice) | point mIoU (best of 3) | box mIoU |",
        "|---|---|---|---|",
        f"| {card['eval']['resolution']} px | {m['point_miou']:.3f} | {m['point_best3_miou']:.3f} | {m['box_miou']:.3f} |",
    ]
    if cam:
        wh = "x".join(map(str, card["eval"].get("camera_wh", [640, 480])))
        lines.append(f"| {wh}, resized (seed {card['eval'].get('camera_seed')}) | {m['camera_point_miou']:.3f} | "
                     f"{m['camera_point_best3_miou']:.3f} | {m['camera_box_miou']:.3f} |")
    lines += ["", f"This file was kept because it had the best held-out `{card.get('selected_on', 'point_miou')}`; "
                  "masks are compared at the model's input resolution here, at the frame's in the benchmark below.", ""]
    if bench:
        lines += [f"`bench/bench_sam_tiny.py` at 640x480 (weights of step {bench.get('weights_step')}):", "",
                  "| dataset | instances | point mIoU | box mIoU | point BF1@2px |", "|---|---|---|---|---|"]
        for r in bench["rows"]:
            lines.append(f"| {r['dataset']} | {r['instances']} | {r['point mIoU']:.3f} | {r['box mIoU']:.3f} | "
                         f"{r['point BF1@2px']:.3f} |")
        if bench.get("natural_by_size"):
            lines += ["", f"Natural (held-out) instances by their area at the {S} px input (a 640x480 frame shrinks "
                          f"{shrink:.1f}x per side, so a fragment of {round(shrink ** 2)} px becomes about one input pixel):", "",
                      "| area at input (px) | instances | share | point mIoU | box mIoU |", "|---|---|---|---|---|"]
            lines += [f"| {r['area at input (px)']} | {r['instances']} | {r['share']:.2f} | {r['point mIoU']:.3f} | "
                      f"{r['box mIoU']:.3f} |" for r in bench["natural_by_size"]]
        ci = bench.get("natural_ci95_frame_bootstrap")
        if ci:
            lines += ["", f"Natural (held-out, {bench['natural_frames']} frames), 95 % intervals from a bootstrap over "
                          f"frames: point {ci['point']['mean']:.3f} [{ci['point']['low']:.3f}, {ci['point']['high']:.3f}], "
                          f"box {ci['box']['mean']:.3f} [{ci['box']['low']:.3f}, {ci['box']['high']:.3f}]."]
            first = bench.get("natural_first_frames")
            if first and bench["natural_frames"] > first["frames"]:
                lines[-1] += (f" Its first {first['frames']} frames (the benchmark's size until the step-18800 weights): "
                              f"point {first['point_miou']:.3f}, box {first['box_miou']:.3f}.")
        met = bench["targets_met"]
        lines += ["", f"Quality targets on natural (point >= 0.70, box >= 0.80): "
                      f"{'met' if all(met.values()) else 'NOT met yet'} ({met})"
                      + ("; masks refined as in \"Mask refinement\" below." if bench.get("mask_refine") else ".")]
    lines += ["", "Learning curve (held-out evaluations; prompt overlap = IoU between the masks of two different "
                  "objects' box prompts in one image: 0 for ground truth, 1 when the prompt is ignored):", "",
              "| step | stage | input px | LR | point mIoU | best of 3 | box mIoU | prompt overlap | 640x480 point | 640x480 box |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    fmt = lambda c, k, d=3: f"{c[k]:.{d}f}" if k in c else ""  # noqa: E731
    lr_text = lambda c: f"{c['lr']:.1e}" if "lr" in c else ""  # noqa: E731 - older evaluations did not record it
    lines += [f"| {c['step']} | {c.get('stage', FIXED_FOURIER_STAGE)} | {p} | {lr_text(c)} | {c['point_miou']:.3f} | "
              f"{c['point_best3_miou']:.3f} | {c['box_miou']:.3f} | {fmt(c, 'prompt_overlap', 2)} | "
              f"{fmt(c, 'camera_point_miou')} | {fmt(c, 'camera_box_miou')} |" for c, p in zip(curve, px)]
    bug = [c["step"] for c in curve if c.get("stage") == FOURIER_BUG_STAGE]
    if bug:
        first = max(bug)
        lines += ["", f"Up to step {first} the prompt encoder's random Fourier matrix had transformers' initialisation "
                      "(std = hidden / 2 = 64, trainable) instead of Meta's (std 1, fixed): every point and box was "
                      "encoded as ~100 sine cycles across the image, a positional hash the decoder could not learn to "
                      f"localise with, and both point and box mIoU stalled below 0.2. From step {first} on, the image "
                      "encoder of that run was kept and the prompt encoder and mask decoder were re-initialised with "
                      "the fixed matrix (a one-off restart of that run, since removed from the code); the curriculum and "
                      "the LR schedule restarted there."]
    mixed = [(c["step"], p) for c, p in zip(curve, px) if c.get("stage", "").startswith(MIXED_RENDER_STAGE_PREFIX)]
    if mixed:
        first, mpx = min(mixed)
        lines += ["", f"Until just before the evaluation at step {first}, every training image was rendered at the "
                      f"{mpx} px input size. The benchmark feeds 640x480 frames resized to the input, whose textures are finer and "
                      "whose small fragments shrink to a few pixels; the model scored clearly lower on them than on "
                      "the same scenes rendered at the input size (the benchmark's two natural rows). Since then each training image is rendered with "
                      "its longest side drawn from `render_sides` and resized like a frame, the held-out evaluation "
                      "also runs on 640x480 renders, and that score (`camera_point_miou`) decides which weights ship."]
    marks = []  # curve index of each change's first evaluation at the new size
    for ch in input_changes(card):
        at = [i for i, p in enumerate(px) if i > 0 and p == ch["to_px"] and px[i - 1] == ch["from_px"]
              and str(curve[i].get("stage", "")).startswith(INPUT_CHANGE_STAGE_PREFIX)]
        if not at or "camera_point_miou" not in curve[at[0]] or "camera_point_miou" not in curve[at[0] - 1]:
            continue
        marks.append(at[0])
        b, a = curve[at[0] - 1], curve[at[0]]
        lines += ["", f"At step {a['step']} the input grew from {ch['from_px']} to {ch['to_px']} px "
                      "(`scripts/resize_embedded.py`): the encoder's position embedding and its global blocks' "
                      "relative-position tables were interpolated to the larger token grid "
                      "(`backend/models/resize.py`), as ViTDet and SAM do to run a pretrained encoder at another size. "
                      f"Before any training at the new size, the 640x480 held-out point mIoU went from "
                      f"{b['camera_point_miou']:.3f} to {a['camera_point_miou']:.3f} and box from "
                      f"{b['camera_box_miou']:.3f} to {a['camera_box_miou']:.3f}: small fragments keep more input pixels."]
    cyc = card.get("lr_cycle_from")
    # the input size the current cycle trained at: that of the last change at or before the cycle's start
    start = max([i for i in marks if cyc is not None and curve[i]["step"] <= cyc], default=None)
    cyc_px = px[start] if start is not None else px[0] if px else None
    at_cyc_px = [c for c, p in zip(curve, px) if "camera_point_miou" in c and p == cyc_px and cyc is not None]
    before = [c["camera_point_miou"] for c in at_cyc_px if c["step"] <= cyc]
    after = [c for c in at_cyc_px if c["step"] > cyc
             and not str(c.get("stage", "")).startswith(INPUT_CHANGE_STAGE_PREFIX)]
    if start is not None and after:
        low = min(after, key=lambda c: c["camera_point_miou"])
        lines += ["", f"A new learning-rate cycle at {cyc_px} px started at step {cyc} (`--rewarm --lr {cfg['lr']}`, "
                      f"cosine to step {cfg['steps']}): the 640x480 point mIoU was lowest at step {low['step']} "
                      f"({low['camera_point_miou']:.3f}) and reached {after[-1]['camera_point_miou']:.3f} at step "
                      f"{after[-1]['step']}."]
    elif before and after:
        low = min(after, key=lambda c: c["camera_point_miou"])
        lines += ["", f"At step {cyc} the previous cycle had decayed to its floor and the 640x480 held-out score had "
                      f"flattened ({min(before[-4:]):.3f}-{max(before[-4:]):.3f} over its last four evaluations), so a "
                      f"new cycle started there (`--rewarm --lr {cfg['lr']}`): the 640x480 point "
                      f"mIoU first dipped (lowest {low['camera_point_miou']:.3f} at step {low['step']}), then passed "
                      f"the previous best ({max(before):.3f}) and reached {after[-1]['camera_point_miou']:.3f} "
                      f"at step {after[-1]['step']}."]
    if marks and px and curve[marks[-1]]["step"] == card["step"] and marks[-1] == len(curve) - 1:
        a, b = curve[marks[-1]], curve[marks[-1] - 1]
        lines += ["", f"This file is the step-{card['step']} weights at {px[-1]} px without training at that size. "
                      f"On the held-out 640x480 evaluation they score point {a['camera_point_miou']:.3f} / box "
                      f"{a['camera_box_miou']:.3f} against {b['camera_point_miou']:.3f} / {b['camera_box_miou']:.3f} "
                      f"at {px[marks[-1] - 1]} px; they ship until a run trained at {px[-1]} px beats them on "
                      f"`{card.get('selected_on', 'camera_point_miou')}`."]
    later = card.get("not_kept") or []
    if later:
        lines += ["", f"Later evaluations that did not replace these weights (selection on `{card.get('selected_on')}`, "
                      "which they had to beat):", "",
                  "| step | stage | input px | learning-rate cycle | 640x480 point mIoU | 640x480 box mIoU |", "|---|---|---|---|---|---|"]
        lines += [f"| {e['step']} | {e.get('stage', '')} | {e.get('input_px', '')} | "
                  f"steps {e.get('lr_cycle_from')}-{e.get('lr_cycle_to')}, peak {e.get('peak_lr')}, warmup {e.get('warmup')} | "
                  f"{fmt(e, 'camera_point_miou')} | {fmt(e, 'camera_box_miou')} |" for e in later]
    if bench:
        lines += refinement_section(bench)
    lines += history_section(card, curve, px)
    lines += ["", "## Limits",
              "- trained only on synthetic 2D shape scenes: it has never seen a photograph or depth;",
              f"- {S} px input: the decoder's masks are coarse at 640x480 (one low-res mask pixel is "
              f"{640 / (4 * spec.grid):.1f} image pixels);",
              "  the guided filter recovers boundaries only where the object's colour differs from what is next to it,",
              "  and it lowers textureless box mIoU, where objects share their neighbours' colour (table above);",
              "- pretraining resumes from this file (`python -m backend.training.pretrain`); the file is replaced when",
              f"  the held-out `{card.get('selected_on', 'point_miou')}` improves."]
    (WEIGHTS_DIR / "MODEL_CARD.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {WEIGHTS_DIR / 'MODEL_CARD.md'}")


def refinement_section(bench: dict) -> list[str]:
    """How the benchmark's masks were upscaled, and the same weights' scores with SAM's plain bilinear upscale."""
    cfg = bench.get("mask_refine")
    if not cfg:
        return ["", "Masks in this benchmark are SAM's bilinear upscale of the low-res logits (no refinement)."]
    plain_path = ROOT / "bench" / "results" / f"bench_sam_tiny__shipped__seed{bench['natural_seed']}__bilinear.json"
    out = ["", "## Mask refinement",
           "The masks above (and in the studio, the evaluator and every experiment on sam-tiny) are upscaled to the frame "
           "through a colour-guided filter (`backend/models/refine.py`: the fast guided filter of He et al.; radius "
           f"{cfg['radius']} px, eps {cfg['eps']}, logits / {cfg['temperature']} through a sigmoid, fitted on a "
           f"{cfg['subsample']}x coarser grid). Its parameters were chosen on validation seed 515151 (frames 0-59), "
           "never on the test seed. The decoder's logits are the same; only the upscale differs."]
    if plain_path.exists():
        plain = json.loads(plain_path.read_text())
        by_name = {r["dataset"]: r for r in plain["rows"]}
        out += ["", "The same weights and logits with SAM's bilinear upscale (`bench/bench_sam_tiny.py --refine none`):", "",
                "| dataset | point mIoU refined / bilinear | box mIoU refined / bilinear | point BF1@2px refined / bilinear |",
                "|---|---|---|---|"]
        for r in bench["rows"]:
            q = by_name.get(r["dataset"])
            if q:
                out.append(f"| {r['dataset']} | {r['point mIoU']:.3f} / {q['point mIoU']:.3f} | {r['box mIoU']:.3f} / "
                           f"{q['box mIoU']:.3f} | {r['point BF1@2px']:.3f} / {q['point BF1@2px']:.3f} |")
        ci = plain.get("natural_ci95_frame_bootstrap")
        if ci:
            out += ["", f"Bilinear, natural (held-out), 95 % intervals: point {ci['point']['mean']:.3f} "
                        f"[{ci['point']['low']:.3f}, {ci['point']['high']:.3f}], box {ci['box']['mean']:.3f} "
                        f"[{ci['box']['low']:.3f}, {ci['box']['high']:.3f}]."]
    return out


def history_section(card: dict, curve: list[dict], px: list[int]) -> list[str]:
    """What was tried when: the curve's stages (from the card JSON), the benchmark runs of other and earlier
    weights on the validation seed (their JSON in bench/results/), and the hand-written notes of HISTORY.md."""
    out = ["", "## History", "Stages of the pretraining run (consecutive evaluations of one stage and input size; "
                              "the learning curve above has each of them):", "",
           "| steps | stage | input px | evaluations | best 640x480 point mIoU (step) |", "|---|---|---|---|---|"]
    groups: list[list[tuple[dict, int]]] = []
    for c, p in zip(curve, px):
        if groups and (groups[-1][-1][0].get("stage"), groups[-1][-1][1]) == (c.get("stage"), p):
            groups[-1].append((c, p))
        else:
            groups.append([(c, p)])
    for g in groups:
        steps = [c["step"] for c, _ in g]
        cam = [c for c, _ in g if "camera_point_miou" in c]
        best = max(cam, key=lambda c: c["camera_point_miou"]) if cam else None
        out.append(f"| {steps[0]}{'' if steps[0] == steps[-1] else f'-{steps[-1]}'} | "
                   f"{g[0][0].get('stage', FIXED_FOURIER_STAGE)} | {g[0][1]} | {len(g)} | "
                   + (f"{best['camera_point_miou']:.3f} ({best['step']})" if best else "") + " |")
    runs = []
    for path in sorted((ROOT / "bench" / "results").glob("bench_sam_tiny__*.json")):
        b = json.loads(path.read_text())
        ci = b.get("natural_ci95_frame_bootstrap")
        if not ci:
            continue
        runs.append(f"| `{path.name}` | `{b.get('command', '')}` | {b.get('weights_step') or ''} | "
                    f"{b.get('natural_seed')} | {b.get('natural_frames')} | "
                    f"{'guided filter' if b.get('mask_refine') else 'bilinear'} | "
                    f"{ci['point']['mean']:.3f} [{ci['point']['low']:.3f}, {ci['point']['high']:.3f}] | "
                    f"{ci['box']['mean']:.3f} [{ci['box']['low']:.3f}, {ci['box']['high']:.3f}] |")
    if runs:
        out += ["", "`bench/bench_sam_tiny.py` runs of the shipped and of earlier weights at 640x480 (natural held-out "
                    "frames, 95 % frame-bootstrap intervals; seed 515151 is the validation seed, never the test seed):",
                "", "| JSON | command | recorded step | seed | frames | masks | point mIoU | box mIoU |",
                "|---|---|---|---|---|---|---|---|"] + runs
    notes = WEIGHTS_DIR / "HISTORY.md"
    if notes.exists():
        out += ["", notes.read_text().rstrip("\n")]
    return out


if __name__ == "__main__":
    main()

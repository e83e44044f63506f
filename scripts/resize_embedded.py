"""Move the shipped sam-tiny weights (and a local pretraining checkpoint) to the registry's input size.

    python scripts/resize_embedded.py [--workspace sessions]

When `backend/models/registry.py` changes sam-tiny's `image_size`, the weights trained at the old size no longer
fit: the encoder's position embedding and its global blocks' relative-position tables are sized by the token grid.
This interpolates them (backend/models/resize.py), measures the held-out metrics of the result at the new size
(the bar the next pretraining run must clear), and writes the weights and card atomically. A local checkpoint in
<workspace>/pretrain/sam-tiny/ is converted too, its AdamW moments of the resized tensors dropped (they restart),
so `python -m backend.training.pretrain` resumes from it. Running it again when nothing differs changes nothing.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402
from safetensors.torch import load_file  # noqa: E402

from backend.models.embedded import embedded_metrics, input_changes, save_embedded, weights_path  # noqa: E402
from backend.models.registry import build_model, model_spec  # noqa: E402
from backend.models.resize import resize_grid_tensors  # noqa: E402
from backend.models.state_dict import load_state  # noqa: E402
from backend.training.checkpoint import save_checkpoint  # noqa: E402
from backend.training.pretrain.card import INPUT_CHANGE_STAGE_PREFIX  # noqa: E402
from backend.training.pretrain.evaluate import evaluate_heldout  # noqa: E402

NAME = "sam-tiny"


def stage_label(old: int, new: int) -> str:
    """Curve label of the evaluation that records a change of input size."""
    return f"{INPUT_CHANGE_STAGE_PREFIX}{new} px (position embeddings interpolated from {old} px)"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workspace", type=Path, default=ROOT / "sessions")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--weights-root", type=Path, default=None, help="folder of the weights and card (default: the repo's)")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    spec = model_spec(NAME)
    model = build_model(NAME)
    target = model.state_dict()
    root = a.weights_root
    raw = load_file(str(weights_path(NAME, root=root)))
    old = int(raw["vision_encoder.pos_embed"].shape[1]) * spec.patch
    state, changed = resize_grid_tensors(raw, target)
    card = embedded_metrics(NAME, root=root) or {}
    if changed:
        load_state(model, state, weights_path(NAME, root=root))
        card_eval = card.get("eval") or {}
        m = evaluate_heldout(model.eval(), n_images=int(card_eval.get("images", 48)))
        entry = {"step": card.get("step"), "stage": stage_label(old, spec.image_size), "input_px": spec.image_size, **m}
        curve = [c if "input_px" in c else dict(c, input_px=old) for c in card.get("curve", [])]
        card = card | {"metrics": m, "curve": curve + [entry],
                       "eval": card_eval | {"resolution": spec.image_size},
                       "input_resized": input_changes(card) + [{"step": card.get("step"), "from_px": old, "to_px": spec.image_size}]}
        save_embedded(model, card, root=root)
        print(f"shipped weights: {old} -> {spec.image_size} px, {len(changed)} tensors interpolated; held-out "
              f"640x480 point mIoU {m['camera_point_miou']:.3f}, box {m['camera_box_miou']:.3f}")
    else:
        print(f"shipped weights already at {spec.image_size} px")
    ck_path = a.workspace / "pretrain" / NAME / "checkpoint.pt"
    if not ck_path.exists():
        return
    ck = torch.load(ck_path, map_location="cpu", weights_only=True)
    ck_old = int(ck["model"]["vision_encoder.pos_embed"].shape[1]) * spec.patch
    ck["model"], ck_changed = resize_grid_tensors(ck["model"], target)
    if not ck_changed:
        print(f"{ck_path} already at {spec.image_size} px")
        return
    names = [n for n, p in model.named_parameters() if p.requires_grad]  # pretrain's AdamW parameter order
    drop = {i for i, n in enumerate(names) if n in ck_changed}
    ck["optimizer"]["state"] = {i: s for i, s in ck["optimizer"]["state"].items() if int(i) not in drop}
    ck["curve"] = [c if "input_px" in c else dict(c, input_px=ck_old) for c in ck.get("curve", [])]
    if changed and card.get("step") == ck.get("step"):
        ck["curve"].append(card["curve"][-1])
    save_checkpoint(ck_path, ck)
    print(f"{ck_path}: {ck_old} -> {spec.image_size} px at step {ck.get('step')}, AdamW moments of "
          f"{len(drop)} tensors reset")


if __name__ == "__main__":
    main()

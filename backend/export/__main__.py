"""`python -m backend.export --model <name | run folder> --out <dir>`: export a model for a torch-free runtime."""

from __future__ import annotations

import argparse
import json
import sys

from backend.errors import RepSAMError

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m backend.export", description=(
        "Export a SAM (sam-tiny, a checkpoint, random:<size>) or a fine-tune run folder (its PEFT adapter merged, "
        "its depth-fusion head included) as ONNX + pre/post-processing + model card + the torch-free runtime."))
    ap.add_argument("--model", required=True, help="model name, checkpoint path or run folder")
    ap.add_argument("--out", required=True, help="folder to write (must not exist or be empty)")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --out folder")
    ap.add_argument("--weights-dir", default=None, help="folder with real SAM checkpoints (for sam-vit-b/l/h)")
    ap.add_argument("--no-encoder-check", action="store_true",
                    help="skip running the encoder through torch and onnxruntime once to record their difference")
    a = ap.parse_args(argv)
    from backend.export.exporter import export_model

    try:
        res = export_model(a.model, a.out, overwrite=a.overwrite, check_encoder=not a.no_encoder_check,
                           weights_dir=a.weights_dir)
    except RepSAMError as e:
        print(f"export failed: {e}", file=sys.stderr)
        return 2
    print(f"exported {res.card['model']['label']} (adapter {res.card['adapter'] or 'none'}, depth fusion "
          f"{res.card['depth_fusion'] or 'none'}) to {res.out}")
    print("parity check (max |onnx - torch|): " + json.dumps(res.card["parity_check"]))
    print(f"run it: PYTHONPATH={res.out / 'runtime'} python -c \"from backend.export.runtime import OnnxPredictor; "
          f"p = OnnxPredictor('{res.out}')\"")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

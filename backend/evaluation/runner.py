"""Evaluate models on every labelled instance of a dataset split and record why each one failed.

Every instance at or above `min_area_px` is prompted deterministically, as the evaluator does it (the interior
point farthest from the boundary, and the tight box), through each model's `SamPredictor` — the same code path
as the studio's `Engine.segment`, so a record's IoU is what a person clicking there would see. A single point
keeps SAM's best-scored of its three masks. The "clicks" prompt runs the RITM click protocol instead
(`backend.evaluation.clicks`): one record per object with its click sequence and the IoU after each click.
Records are appended to `<out>/instances.jsonl` as each frame finishes, so an interrupted run resumes where it
stopped (and a larger `max_frames` extends a finished one); `<out>/summary.json` is rewritten at the end.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from backend.atomic import atomic_write_json
from backend.data import open_dataset
from backend.errors import ConfigError
from backend.evaluation.attributes import instance_attributes
from backend.evaluation.config import PROMPT_KINDS, EvaluationConfig
from backend.evaluation.records import append_records, done_frames, read_records, scan_records
from backend.evaluation.breakdown import summarize
from backend.evaluation.clicks import THRESHOLDS, click_sequence, noc
from backend.evaluation.effort import effort_summary
from backend.models.loading import load_model
from backend.models.merged import MergedEncoder
from backend.models.predictor import SamPredictor
from backend.models.prefetch import weights_identity
from backend.models.prompt import Prompt
from backend.training.metrics import boundary_f1, iou
from backend.training.prompts import eval_prompts

__all__ = ["PROMPT_KINDS", "EvaluationConfig", "evaluate_dataset", "read_records"]

Progress = Callable[[int, int, str], None]


def _saved_config(path: Path) -> Any:
    """The config.json of an existing evaluation folder; a damaged one is a ConfigError saying what to do."""
    try:
        return json.loads(path.read_bytes().decode("utf-8"))
    except (UnicodeDecodeError, ValueError, OSError) as exc:
        raise ConfigError(f"{path} is damaged ({type(exc).__name__}: {exc}); delete that evaluation folder to "
                          "start it over, or choose another --out / name") from None


def _prompts(kind: str, mask: np.ndarray) -> list[tuple[str, Prompt]]:
    point, box = eval_prompts(mask)
    out = []
    if kind in ("point", "both"):
        out.append(("point", Prompt(points=point[None], labels=np.ones(1, dtype=np.int64))))
    if kind in ("box", "both"):
        out.append(("box", Prompt(box=box)))
    return out


def _click_record(pred: SamPredictor, gt: np.ndarray, max_clicks: int) -> dict[str, Any]:
    """The record fields of one object's click sequence (`backend.evaluation.clicks`): the clicks [x, y, label],
    the IoU and predicted IoU after each, NoC@85/90; `iou` / `bf1` are those of the final mask."""
    seq = click_sequence(pred, gt, max_clicks=max_clicks)
    out: dict[str, Any] = {"prompt": "clicks", "iou": seq["ious"][-1],
                           "bf1": round(boundary_f1(seq["mask"], gt, tol_px=2.0)[0], 6),
                           "score": seq["scores"][-1], "point": [float(v) for v in seq["clicks"][0][:2]],
                           "box": None, "clicks": seq["clicks"], "ious": seq["ious"], "scores": seq["scores"]}
    for t in THRESHOLDS:
        k, ok = noc(seq["ious"], t, max_clicks=max_clicks)
        out[f"noc{round(t * 100)}"], out[f"reached{round(t * 100)}"] = k, ok
    return out


def evaluate_dataset(config: EvaluationConfig, *, device: str = "cpu", progress: Progress | None = None,
                     should_stop: Callable[[], bool] | None = None, cache: Any = None,
                     merged_adapters: bool = True, backend: str = "torch") -> dict[str, Any]:
    """Run (or resume) the evaluation of `config`; returns the summary (also written to summary.json).

    Args:
        config: what to evaluate.
        device: torch device of the models.
        progress: called as progress(frames_done, frames_total, message) after each frame.
        should_stop: polled between frames; True stops early (records so far are kept).
        cache: an embedding cache shared by the predictors (e.g. the studio's on-disk one); a private one if None.
        merged_adapters: embed a run's images with its PEFT adapter merged into a copy of the encoder
            (`backend.models.merged.MergedEncoder`: the same masks, faster; one more copy of the encoder's weights).
        backend: `torch`, or the exported encoder in `onnxruntime` / `openvino`, or its dynamic-int8 version in
            `onnxruntime-int8` (`backend.export.encoder`; the graphs are kept under <out>/onnx).
    """
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    saved = out / "config.json"
    same = lambda d: {k: v for k, v in d.items() if k != "max_frames"}  # noqa: E731 - more frames extend a run
    if saved.exists() and same(_saved_config(saved)) != same(config.to_dict()):
        raise ConfigError(f"{out} holds an evaluation with another config ({saved}); choose another --out or "
                          "delete that folder to start over")
    atomic_write_json(saved, config.to_dict())
    jsonl = out / "instances.jsonl"
    label = dict(zip(config.models, config.labels))
    done = done_frames(read_records(jsonl))  # a frame whose batch a crash cut short is redone
    ds = open_dataset(config.dataset, split=config.split)
    name = Path(config.dataset).name
    n = len(ds) if config.max_frames is None else min(len(ds), config.max_frames)
    predictors = {}
    for m in config.models:
        run = Path(m).expanduser()
        # a run's adapter gets a content identity, so an on-disk cache shared by processes never mixes two runs
        identity = weights_identity(run) if run.is_dir() else ""
        handle = load_model(m, device=device)
        adapter = handle.active_adapter
        if backend != "torch":
            from backend.export.encoder import OnnxEncoder, encoder_folder

            encoder = OnnxEncoder(handle, adapter, encoder_folder(out / "onnx", handle.model_id, identity or "base"),
                                  engine=backend)
        else:
            encoder = MergedEncoder(handle, adapter) if merged_adapters and adapter is not None else None
        predictors[m] = SamPredictor(handle, adapter=adapter, identity=identity, encoder=encoder,
                                     **({} if cache is None else {"cache": cache}))
    for frame in ds.iter_frames(range(n)):  # a corrupt frame is reported (ds.skipped) and skipped
        index = int(frame.meta["index"])
        if should_stop is not None and should_stop():
            break
        todo = [m for m in config.models if (index, label[m]) not in done]
        ids = [int(k) for k in frame.instance_ids if int((frame.instances == k).sum()) >= config.min_area_px]
        records: list[dict[str, Any]] = []
        attrs = {k: instance_attributes(frame, k) for k in ids} if todo else {}
        for m in todo:
            pred = predictors[m]
            pred.set_image(frame)
            for k in ids:
                gt = frame.instances == k
                if config.prompt == "clicks":
                    records.append({"dataset": name, "frame_index": index, "frame_id": str(ds.ids[index]),
                                    "instance_id": k, "model": label[m],
                                    **_click_record(pred, gt, config.max_clicks), **attrs[k]})
                    continue
                for kind, prompt in _prompts(config.prompt, gt):
                    p = pred.predict(prompt, multimask=kind == "point")
                    best = int(np.argmax(p.scores))
                    mask = p.masks[best]
                    records.append({"dataset": name, "frame_index": index,
                                    "frame_id": str(ds.ids[index]), "instance_id": k,
                                    "model": label[m], "prompt": kind, "iou": round(iou(mask, gt), 6),
                                    "bf1": round(boundary_f1(mask, gt, tol_px=2.0)[0], 6),
                                    "score": round(float(p.scores[best]), 6),
                                    "point": [round(float(v), 2) for v in prompt.points[0]] if kind == "point"
                                    else None,
                                    "box": [round(float(v), 2) for v in prompt.box] if kind == "box" else None,
                                    **attrs[k]})
            if not ids:  # a frame without instances still counts as done for this model
                records.append({"dataset": name, "frame_index": index, "model": label[m], "empty": True})
        for r in records:  # how many records each (frame, model) batch holds: a torn batch is seen as unfinished
            r["batch"] = sum(1 for q in records if q["model"] == r["model"])
        append_records(jsonl, records)
        done.update((index, label[m]) for m in todo)
        if progress is not None:
            progress(index + 1, n, f"frame {index + 1}/{n}: {len(ids)} instances")
    for pred in predictors.values():
        pred.close()
    scan = scan_records(jsonl)
    records = [r for r in scan.records if not r.get("empty")]
    whole = done_frames(scan.records)
    summary = {"config": config.to_dict(), "frames": n, "skipped_frames": [list(s) for s in ds.skipped],
               "skipped_lines": [list(s) for s in scan.skipped[:100]], "n_skipped_lines": len(scan.skipped),
               "complete": all(len({i for i, lab in whole if lab == label[m]}) + len(ds.skipped) >= n
                               for m in config.models),
               **summarize(records)}
    if config.prompt == "clicks":
        summary["effort"] = effort_summary(records, max_clicks=config.max_clicks)
    atomic_write_json(out / "summary.json", summary, allow_nan=False)
    return summary


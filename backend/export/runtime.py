"""The torch-free runtime of an exported model (numpy, OpenCV, onnxruntime): SAM's `set_image` / `predict`.

    from backend.export.runtime import OnnxPredictor
    p = OnnxPredictor("/robot/models/repsam")        # a folder written by `python -m backend.export`
    p.set_image(rgb, depth=depth_m)                  # uint8[H, W, 3]; depth float[H, W] metres (depth-fusion models)
    pred = p.predict(points=[[320, 240]], labels=[1])   # or predict(prompt) with a Prompt, box=[x0, y0, x1, y1]
    pred = p.predict(points=[[320, 240]], labels=[1], mask_input=pred.low_res_logits[pred.best])

Coordinates are original-image pixels (x, y), boxes XYXY, as in `backend.models.predictor.SamPredictor`, and the
result is the same `MaskPrediction` (masks bool[K, H, W] at the frame, scores float32[K], low-res logits). The
preprocessing and the mask upscale follow the folder's `preprocess.json` / `postprocess.json`, with torch's own
resize rules (`backend.export.resample`) and, where the model has one, the same guided filter
(`backend.models.guided`). Nothing here imports torch: the exported folder carries this module and the few
torch-free ones it needs under `runtime/` (put that folder on PYTHONPATH on the robot).
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from backend.errors import ExportError, ModelError, PromptError
from backend.export.resample import antialias_matrix, geometry_of, linear_matrix, nearest_exact_index, resize_planes
from backend.models.guided import GuidedRefineConfig, GuideStats, guide_stats, guided_filter
from backend.models.prediction import MaskPrediction

__all__ = ["OnnxPredictor", "MaskPrediction"]


@dataclass(frozen=True)
class _Image:
    embedding: np.ndarray  # float32[1, C, g, g]
    orig_hw: tuple[int, int]
    resized_hw: tuple[int, int]
    guide: GuideStats | None
    embed_ms: float


def _session(path: Path, threads: int | None) -> Any:
    import onnxruntime as ort

    opts = ort.SessionOptions()
    if threads:
        opts.intra_op_num_threads = int(threads)
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])


class _OpenVinoSession:
    """An OpenVINO CPU compile of an ONNX graph with onnxruntime's `run(output_names, feeds)` call."""

    def __init__(self, path: Path, threads: int | None) -> None:
        try:
            import openvino as ov
        except ImportError as e:
            raise ExportError("engine='openvino' needs the openvino package (pip install openvino)") from e
        config = {"INFERENCE_NUM_THREADS": int(threads)} if threads else {}
        self._compiled = ov.Core().compile_model(str(path), "CPU", config)
        self._request = self._compiled.create_infer_request()
        self._lock = threading.Lock()  # one infer request: calls from several threads take turns

    def run(self, names: list[str] | None, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        with self._lock:  # copied out before the next call reuses the request's buffers
            res = self._request.infer(feeds)
            outs = {o.get_any_name(): np.array(res[o]) for o in self._compiled.outputs}
        return [outs[n] for n in (names or list(outs))]


ENGINES = ("onnxruntime", "openvino")


class OnnxPredictor:
    """Embed an image once with the exported encoder, then decode prompts with the exported decoder.

    Args:
        folder: an export folder (`encoder.onnx`, `decoder_multi.onnx`, `decoder_single.onnx`,
            `preprocess.json`, `postprocess.json`).
        encoder: another encoder graph in that folder to use instead (e.g. `encoder.int8.onnx`).
        threads: intra-op threads (None = the engine's default, every core).
        engine: what runs the encoder: `onnxruntime`, or `openvino` (its CPU plugin, when installed); the small
            decoder graphs always run in onnxruntime.
    """

    def __init__(self, folder: str | Path, *, encoder: str = "encoder.onnx", threads: int | None = None,
                 engine: str = "onnxruntime") -> None:
        if engine not in ENGINES:
            raise ExportError(f"engine must be one of {ENGINES}, got {engine!r}")
        self.folder = Path(folder)
        try:
            self.pre = json.loads((self.folder / "preprocess.json").read_text())
            self.post = json.loads((self.folder / "postprocess.json").read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ExportError(f"{self.folder} is not an export folder ({e}): write one with "
                              "`python -m backend.export --model <name | run folder> --out <dir>`") from e
        self.image_size = int(self.pre["image_size"])
        self.low_res_size = int(self.post["low_res_size"])
        self.needs_depth = bool(self.pre.get("depth"))
        g = self.post.get("guided_filter")
        self.refine = GuidedRefineConfig(**g) if g else None
        self.engine = engine
        enc = self.folder / encoder
        self._encoder = _session(enc, threads) if engine == "onnxruntime" else _OpenVinoSession(enc, threads)
        self._decoders = {True: _session(self.folder / "decoder_multi.onnx", threads),
                          False: _session(self.folder / "decoder_single.onnx", threads)}
        self._state: _Image | None = None

    # ---- embedding ----------------------------------------------------------------------------------------------
    def preprocess(self, rgb: np.ndarray) -> tuple[np.ndarray, tuple[int, int]]:
        """uint8[H, W, 3] RGB -> float32[1, 3, S, S] model input (resize longest side, normalise, zero pad) and the
        resized (height, width)."""
        S = self.image_size
        h, w = rgb.shape[:2]
        rh, rw = geometry_of((h, w), S)
        x = np.ascontiguousarray(rgb.transpose(2, 0, 1), dtype=np.float32)
        if (rh, rw) != (h, w):
            x = resize_planes(x, antialias_matrix(h, rh), antialias_matrix(w, rw))
        mean = np.asarray(self.pre["pixel_mean"], np.float32)[:, None, None]
        std = np.asarray(self.pre["pixel_std"], np.float32)[:, None, None]
        out = np.zeros((1, 3, S, S), np.float32)
        out[0, :, :rh, :rw] = (x - mean) / std
        return out, (rh, rw)

    def depth_input(self, depth: np.ndarray) -> np.ndarray:
        """float[H, W] metres (0 = missing) -> float32[1, 1, S, S]: nearest-exact resize, zero pad (missing)."""
        S = self.image_size
        d = np.asarray(depth, np.float32)
        h, w = d.shape
        rh, rw = geometry_of((h, w), S)
        if (rh, rw) != (h, w):
            d = d[nearest_exact_index(h, rh)][:, nearest_exact_index(w, rw)]
        out = np.zeros((1, 1, S, S), np.float32)
        out[0, 0, :rh, :rw] = d
        return out

    def set_image(self, image: Any, *, depth: np.ndarray | None = None) -> dict[str, Any]:
        """Embed an image: a uint8[H, W, 3] RGB array (with `depth` float[H, W] metres for a depth-fusion model) or
        anything with `.rgb` and `.depth` (an RGBDFrame). Returns {"embed_ms": wall time in ms, "cache_hit": False}."""
        rgb = getattr(image, "rgb", image)
        if depth is None:
            depth = getattr(image, "depth", None)
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ModelError(f"set_image needs a uint8[H, W, 3] RGB image, got {rgb.dtype}{list(rgb.shape)}")
        t0 = time.perf_counter()
        pixels, resized = self.preprocess(rgb)
        feeds = {"pixels": pixels}
        if self.needs_depth:
            if depth is None:
                raise ModelError("this exported model fuses depth: pass set_image(rgb, depth=<float[H, W] metres>) "
                                 "or a frame with .depth")
            if np.shape(depth) != rgb.shape[:2]:
                raise ModelError(f"depth has shape {np.shape(depth)} but the image is {rgb.shape[:2]}")
            feeds["depth"] = self.depth_input(depth)
        emb = self._encoder.run(["image_embeddings"], feeds)[0]
        guide = guide_stats(rgb, self.refine) if self.refine is not None else None
        ms = (time.perf_counter() - t0) * 1e3
        self._state = _Image(emb, (int(rgb.shape[0]), int(rgb.shape[1])), resized, guide, ms)
        return {"embed_ms": ms, "cache_hit": False}

    @property
    def is_image_set(self) -> bool:
        return self._state is not None

    @property
    def image_embedding(self) -> np.ndarray:
        """float32[1, C, g, g] embedding of the current image."""
        return self._require().embedding

    def _require(self) -> _Image:
        if self._state is None:
            raise ModelError("no image is set: call predictor.set_image(rgb) before predict(...)")
        return self._state

    # ---- decoding -----------------------------------------------------------------------------------------------
    def _to_input(self, xy: np.ndarray, st: _Image) -> np.ndarray:
        out = np.asarray(xy, np.float64).copy()
        out[..., 0] = (out[..., 0] + 0.5) * (st.resized_hw[1] / st.orig_hw[1]) - 0.5
        out[..., 1] = (out[..., 1] + 0.5) * (st.resized_hw[0] / st.orig_hw[0]) - 0.5
        return out

    def _prompt(self, prompt: Any, points: Any, labels: Any, box: Any, mask_input: Any, st: _Image):
        if prompt is not None:
            points, labels = getattr(prompt, "points", None), getattr(prompt, "labels", None)
            box, mask_input = getattr(prompt, "box", None), getattr(prompt, "mask_input", None)
        pts = np.zeros((0, 2)) if points is None else np.asarray(points, np.float64).reshape(-1, 2)
        lab = np.ones(len(pts)) if labels is None else np.asarray(labels, np.float64).reshape(-1)
        if len(lab) != len(pts):
            raise PromptError(f"{len(pts)} points but {len(lab)} labels: give one label (1 positive, 0 negative) each")
        if not set(np.unique(lab)) <= {0.0, 1.0}:
            raise PromptError(f"point labels must be 1 (positive) or 0 (negative), got {sorted(set(lab.tolist()))}")
        if box is not None:
            box = np.asarray(box, np.float64).reshape(-1)
            if box.shape != (4,) or box[2] < box[0] or box[3] < box[1]:
                raise PromptError(f"box must be [x0, y0, x1, y1] with x0 <= x1 and y0 <= y1, got {box.tolist()}")
        if not len(pts) and box is None:
            raise PromptError("an empty prompt: give at least one point or a box")
        H, W = st.orig_hw
        xy = pts if box is None else np.concatenate([pts, box.reshape(2, 2)])
        if len(xy) and (xy.min() < -0.5 or (xy[:, 0] > W - 0.5).any() or (xy[:, 1] > H - 0.5).any()):
            raise PromptError(f"a prompt coordinate lies outside the {W}x{H} image (pixels (x, y))")
        # SAM's ONNX convention: a box is two corner points labelled 2, 3; without a box one padding point (-1)
        if box is None:
            coords, labs = np.concatenate([pts, np.zeros((1, 2))]), np.concatenate([lab, [-1.0]])
        else:
            coords, labs = np.concatenate([pts, box.reshape(2, 2)]), np.concatenate([lab, [2.0, 3.0]])
        s = self.low_res_size
        if mask_input is None:
            mask, has = np.zeros((1, 1, s, s), np.float32), np.zeros(1, np.float32)
        else:
            mask = np.asarray(mask_input, np.float32)
            if mask.shape != (s, s):
                raise PromptError(f"mask_input has shape {mask.shape}, but this model takes low-res logits of shape "
                                  f"({s}, {s}): pass a previous MaskPrediction.low_res_logits[k]")
            mask, has = mask[None, None], np.ones(1, np.float32)
        return (self._to_input(coords, st)[None].astype(np.float32), labs[None].astype(np.float32), mask, has)

    def predict(self, prompt: Any = None, *, points: Any = None, labels: Any = None, box: Any = None,
                mask_input: Any = None, multimask: bool = True, refine: bool = True) -> MaskPrediction:
        """Decode a prompt against the current image: a `Prompt` (or anything with points / labels / box /
        mask_input), or the same as keywords: points float[N, 2] (x, y) pixels, labels int[N] (1 positive,
        0 negative), box float[4] XYXY pixels, mask_input float[s, s] low-res logits of a previous prediction.

        Args:
            multimask: SAM's 3 candidate masks (else 1).
            refine: upscale through the model's guided filter where it has one; False = bilinear.

        Raises:
            ModelError: no image set. PromptError: empty prompt, outside the image, bad shapes.
        """
        st = self._require()
        coords, labs, mask, has = self._prompt(prompt, points, labels, box, mask_input, st)
        t0 = time.perf_counter()
        low, scores = self._decoders[bool(multimask)].run(
            ["low_res_logits", "iou_scores"], {"image_embeddings": st.embedding, "point_coords": coords,
                                               "point_labels": labs, "mask_input": mask, "has_mask_input": has})
        low, scores = low[0], scores[0]
        guide = st.guide if refine else None
        masks = self._masks(low, st, guide)
        ms = (time.perf_counter() - t0) * 1e3
        return MaskPrediction(masks=masks, scores=scores.astype(np.float32), low_res_logits=low.astype(np.float32),
                              timings={"embed_ms": st.embed_ms, "decode_ms": ms, "cache_hit": False},
                              upscale="bilinear" if guide is None else "guided")

    def _masks(self, low: np.ndarray, st: _Image, guide: GuideStats | None) -> np.ndarray:
        """Low-res logits float[K, s, s] -> bool[K, H, W]: SAM's bilinear upscale (to the input, crop, to the frame)
        or the guided filter (one bilinear resize to its coarse grid, crop, sigmoid / temperature, filter)."""
        S, s = self.image_size, low.shape[-1]
        (H, W), (rh, rw) = st.orig_hw, st.resized_hw
        if guide is None:
            mh = linear_matrix(rh, H) @ linear_matrix(s, S)[:rh]
            mw = linear_matrix(rw, W) @ linear_matrix(s, S)[:rw]
            return resize_planes(low, mh, mw) > 0
        lh, lw = guide.low_hw
        side = max(1, int(round(S * max(lh / rh, lw / rw))))
        mh, mw = linear_matrix(s, side)[:lh], linear_matrix(s, side)[:lw]
        if mh.shape[0] != lh:  # the crop fell a cell short: resize what there is (as backend.models.refine does)
            mh = linear_matrix(mh.shape[0], lh) @ mh
        if mw.shape[0] != lw:
            mw = linear_matrix(mw.shape[0], lw) @ mw
        x = resize_planes(low, mh, mw)
        p_all = (1.0 / (1.0 + np.exp(-x / np.float32(guide.config.temperature)))).astype(np.float32)
        out = np.zeros((len(p_all), H, W), np.float32)
        for k, p in enumerate(p_all):
            guided_filter(p, guide, out=out[k])
        return out > 0.5

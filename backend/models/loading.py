"""Load SAM models by name or path: the embedded sam-tiny, Meta `.pth`, HQ-SAM's `.pth`, safetensors, Hugging Face
dirs (SamModel or SamHQModel), random init, and fine-tune run folders (their base with the run's adapter and depth
head attached).

    load_model("sam-tiny")                          # the weights shipped in the repo
    load_model("/ckpt/sam_vit_b_01ec64.pth")        # Meta's checkpoint, converted on load (weights_only=True)
    load_model("/ckpt/sam-vit-base")                # a local Hugging Face directory
    load_model("/ckpt/sam_hq_vit_b.pth")            # HQ-SAM's checkpoint (SysCV/sam-hq), converted on load
    load_model("/ckpt/sam2.1_hiera_tiny.pt")        # Meta's SAM 2 / 2.1 checkpoint, converted on load
    load_model("/ckpt/mobile_sam.pt")               # MobileSAM's checkpoint (TinyViT encoder), converted on load
    load_model("random:sam-vit-b", seed=0)          # random init, labelled as such (tests, benchmarks)

The architecture of a checkpoint is read off its tensor shapes (`meta_convert.infer_architecture`), so custom
sizes load too. Every failure names the file and what was expected.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file
from transformers import SamModel

from backend.errors import CheckpointError, ModelError
from backend.models.adapter_config import PEFT_METHODS
from backend.models.depth_config import DepthConfig
from backend.models.depth_fusion import DepthFusion
from backend.models.embedded import embedded_metrics, quality_line, weights_path
from backend.models.handle import LoadedModel, ModelInfo
from backend.models.hq_model import HQSamModel
from backend.models.hq_sam import convert_hq_state_dict, hq_architecture, is_hq_layout
from backend.models.preflight import check_hf_dir
from backend.models.meta_convert import Architecture, convert_meta_state_dict, infer_architecture, is_meta_layout
from backend.models.mobile_sam import MobileSamModel
from backend.models.mobile_sam_convert import (convert_mobile_sam_state_dict, is_mobile_sam_layout,
                                               is_mobile_sam_official, mobile_sam_architecture)
from backend.models.registry import MODELS, ConvStem, build_model, model_spec
from backend.models.run_folder import RunPaths, is_run_folder, read_run_model
from backend.models.sam2_convert import convert_sam2_state_dict, is_sam2_layout, is_sam2_meta_layout, sam2_architecture
from backend.models.sam2_model import Sam2ImageModel
from backend.models.state_dict import load_state

__all__ = ["list_models", "load_model", "load_checkpoint", "random_model", "attach_run", "load_depth_head",
           "find_weights", "RANDOM_PREFIX", "META_FILES"]

RANDOM_PREFIX = "random:"
EMBEDDED = "sam-tiny"
META_FILES = {"sam-vit-b": "sam_vit_b", "sam-vit-l": "sam_vit_l", "sam-vit-h": "sam_vit_h",
              "sam-hq-vit-b": "sam_hq_vit_b", "sam-hq-vit-l": "sam_hq_vit_l", "sam-hq-vit-h": "sam_hq_vit_h",
              **{f"sam2-hiera-{s}": f"sam2*_hiera_{s.replace('-', '_')}" for s in ("tiny", "small", "base-plus", "large")},
              "mobile-sam": "mobile_sam"}
"""Prefix (a glob) of the released checkpoint names per model (Meta's sam_vit_b_01ec64.pth, SysCV's sam_hq_vit_b.pth,
Meta's sam2.1_hiera_tiny.pt, MobileSAM's mobile_sam.pt, ...)."""
HF_DIRS = {"sam-vit-b": "sam-vit-base", "sam-vit-l": "sam-vit-large", "sam-vit-h": "sam-vit-huge",
           "sam-hq-vit-b": "sam-hq-vit-base", "sam-hq-vit-l": "sam-hq-vit-large", "sam-hq-vit-h": "sam-hq-vit-huge",
           **{f"sam2-hiera-{s}": f"sam2.1-hiera-{s}" for s in ("tiny", "small", "base-plus", "large")},
           "mobile-sam": "mobile-sam"}


def _fingerprint(*paths: Path) -> str:
    h = hashlib.blake2b(digest_size=8)
    for p in paths:
        st = p.stat()
        h.update(f"{p.resolve()}|{st.st_size}|{st.st_mtime_ns}".encode())
    return h.hexdigest()


def find_weights(name: str, weights_dir: str | Path | None) -> Path | None:
    """A local checkpoint of registered size `name` in `weights_dir`: Meta's `sam_vit_b*.pth`, or a HF directory
    named `sam-vit-base` (or `name`). None when there is none."""
    if weights_dir is None or name not in META_FILES:
        return None
    d = Path(weights_dir)
    for cand in (d / HF_DIRS[name], d / name):
        if (cand / "config.json").exists():
            return cand
    hits = sorted(d.glob(f"{META_FILES[name]}*.pth")) + sorted(d.glob(f"{META_FILES[name]}*.pt")) + \
        sorted(d.glob(f"{name}*.safetensors"))
    return hits[0] if hits else None


def list_models(*, weights_dir: str | Path | None = None) -> list[dict[str, Any]]:
    """Every model that can be named, with whether its weights are here.

    Args:
        weights_dir: an optional folder searched for real SAM checkpoints (see `find_weights`).

    Returns:
        one dict per model: name, description, kind (`embedded` | `real` | `random`), available (weights present
        or nothing needed), path (str | None), metrics (the shipped card for sam-tiny, else None), label.
    """
    out = []
    for name, spec in MODELS.items():
        if name == EMBEDDED:
            p = weights_path(name)
            present = p.exists()
            card = embedded_metrics(name) if present else None
            quality = quality_line(card)
            out.append({"name": name, "description": spec.description + (f" ({quality})" if quality else ""),
                        "kind": "embedded", "available": present, "path": str(p) if present else None,
                        "metrics": card, "label": name})
        else:
            p = find_weights(name, weights_dir)
            out.append({"name": name, "description": spec.description, "kind": "real", "available": p is not None,
                        "path": None if p is None else str(p), "metrics": None, "label": name})
    for name in MODELS:
        rname = f"{RANDOM_PREFIX}{name}"
        out.append({"name": rname, "description": f"{name} with random weights (tests, benchmarks; useless masks)",
                    "kind": "random", "available": True, "path": None, "metrics": None,
                    "label": f"{name} [random init, not pretrained]"})
    return out


def random_model(name: str, *, seed: int = 0, device: str | torch.device = "cpu") -> LoadedModel:
    """A registered architecture with random weights (seeded, global RNG untouched), labelled `random`."""
    spec = model_spec(name)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        base = build_model(name, device="cpu")
    base.repsam_pretrained = False  # type: ignore[attr-defined]
    info = ModelInfo(name=name, kind="random", source=f"random init (seed={seed})", size=name)
    return LoadedModel(base.to(device), info, spec=spec, model_id=f"random:{name}:seed{seed}")


# ---- checkpoints ----------------------------------------------------------------------------------------------
def _read_state(path: Path) -> dict[str, torch.Tensor]:
    size = path.stat().st_size
    if path.suffix == ".safetensors":
        try:
            return load_file(str(path))
        except (SafetensorError, OSError, ValueError) as e:
            raise CheckpointError(f"{path} ({size} bytes) is not a readable safetensors file ({e}); it may be "
                                  "truncated: re-download or re-export it") from e
    try:
        obj = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises RuntimeError/UnpicklingError/EOFError/... for bad files
        raise CheckpointError(
            f"{path} ({size} bytes) could not be read as a PyTorch checkpoint ({type(e).__name__}: {str(e)[:200]}); "
            "expected Meta's SAM state dict (sam_vit_*.pth) - the file may be truncated or not a checkpoint"
        ) from e
    if isinstance(obj, dict):
        for wrapper in ("model", "state_dict"):
            if wrapper in obj and isinstance(obj[wrapper], dict):
                obj = obj[wrapper]
    if not isinstance(obj, dict) or not obj or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise CheckpointError(f"{path} holds a {type(obj).__name__}, not a SAM state dict of tensors "
                              "(expected Meta's sam_vit_*.pth or a SamModel state dict)")
    return obj


_TIED = ("shared_image_embedding.positional_embedding", "prompt_encoder.shared_embedding.positional_embedding")


def _fill_tied(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """SamModel ties two copies of the prompt Gaussian matrix; files may hold either one (save_pretrained drops one)."""
    a, b = _TIED
    if a in state and b not in state:
        state[b] = state[a]
    elif b in state and a not in state:
        state[a] = state[b]
    return state


def _build(arch: Architecture) -> SamModel:
    if arch.spec.family == "mobile-sam":
        model = MobileSamModel(arch.config, arch.spec.tinyvit)
        model.repsam_spec = arch.spec  # type: ignore[attr-defined]
        return model.eval()
    if arch.spec.family == "sam2":
        model = Sam2ImageModel(arch.config)
        model.repsam_spec = arch.spec  # type: ignore[attr-defined]
        return model.eval()
    if arch.registry_name is not None:
        return build_model(arch.registry_name, device="cpu")
    model = HQSamModel(arch.config) if arch.spec.family == "sam-hq" else SamModel(arch.config)
    if arch.conv_stem:
        model.vision_encoder.patch_embed.projection = ConvStem(arch.spec.hidden, arch.spec.patch)
    model.repsam_spec = arch.spec  # type: ignore[attr-defined]
    return model.eval()


def _load_hf_dir(path: Path) -> tuple[SamModel, Architecture]:
    if not (path / "config.json").exists():
        raise CheckpointError(f"{path} is a directory without config.json: expected a Hugging Face SamModel "
                              "directory (save_pretrained output, e.g. facebook/sam-vit-base downloaded elsewhere)")
    weights = path / "model.safetensors"
    if _model_type(path) in ("sam2", "sam2_video"):
        return _load_sam2_dir(path, weights)
    if _model_type(path) == "sam_hq":  # built from the weights' shapes, as a .pth is (see load_checkpoint)
        if not weights.exists():
            raise CheckpointError(f"{path} is a SamHQModel directory without model.safetensors: expected "
                                  "save_pretrained output (e.g. syscv-community/sam-hq-vit-base downloaded elsewhere)")
        return _from_state(_fill_tied(_read_state(weights)), weights)
    if weights.exists():
        state = _fill_tied(_read_state(weights))
        if any(k.startswith("vision_encoder.patch_embed.projection.0.") for k in state):  # sam-tiny's conv stem
            arch = infer_architecture(state)
            model = _build(arch)
            load_state(model, state, weights)
            return model, arch
    check_hf_dir(path)  # declared sizes against the weights' shapes, before transformers allocates them
    try:
        model, info = SamModel.from_pretrained(str(path), local_files_only=True, output_loading_info=True)
    except (OSError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"{path}: SamModel.from_pretrained failed ({e}); expected a complete Hugging Face "
                              "SamModel directory (config.json + model.safetensors)") from e
    bad = [k for k in info.get("missing_keys", []) if "shared_image_embedding" not in k]
    bad += list(info.get("unexpected_keys", [])) + [str(m) for m in info.get("mismatched_keys", [])]
    if bad:
        raise CheckpointError(f"{path}: the weights do not match its config.json ({len(bad)} problems, e.g. {bad[:3]})")
    arch = infer_architecture(model.state_dict())
    model.repsam_spec = arch.spec  # type: ignore[attr-defined]
    model.shared_image_embedding.positional_embedding.requires_grad_(False)  # fixed in Meta's SAM, as in build_model
    return model.eval(), arch


def _load_sam2_dir(path: Path, weights: Path) -> tuple[SamModel, Architecture]:
    """A transformers Sam2Model / Sam2VideoModel directory: its config.json says the sizes; the image path's
    tensors are loaded (a video model's memory modules are not used by the image path)."""
    from transformers import Sam2Config

    from backend.models.registry import sam2_spec
    from backend.models.sam2_model import Sam2Shape

    if not weights.exists():
        raise CheckpointError(f"{path} is a SAM 2 directory without model.safetensors: expected save_pretrained "
                              "output (e.g. facebook/sam2.1-hiera-tiny downloaded elsewhere)")
    try:
        cfg = Sam2Config.from_pretrained(str(path), local_files_only=True)
        cfg = Sam2Config(vision_config=cfg.vision_config.to_dict(), prompt_encoder_config=cfg.prompt_encoder_config.to_dict(),
                         mask_decoder_config={**cfg.mask_decoder_config.to_dict(), "dynamic_multimask_via_stability": False})
    except (OSError, ValueError, TypeError, KeyError) as e:
        raise CheckpointError(f"{path / 'config.json'} is not a readable SAM 2 config ({e})") from e
    model = Sam2ImageModel(cfg).eval()
    own = model.state_dict()
    state = {k: v for k, v in _fill_tied(_read_state(weights)).items() if k in own}
    load_state(model, state, weights)
    b = cfg.vision_config.backbone_config
    try:
        arch = sam2_architecture(state)
    except CheckpointError:
        shape = Sam2Shape(int(b.hidden_size), int(b.num_attention_heads), tuple(b.blocks_per_stage),
                          tuple(b.global_attention_blocks), tuple(b.window_size_per_stage),
                          tuple(b.window_positional_embedding_background_size),
                          int(cfg.vision_config.fpn_hidden_size), int(cfg.prompt_encoder_config.image_size))
        spec = sam2_spec("custom", shape, f"custom SAM 2 (Hiera blocks per stage {shape.stages})")
        arch = Architecture(cfg, False, None, spec)
    model.repsam_spec = arch.spec  # type: ignore[attr-defined]
    return model, arch


def _model_type(path: Path) -> str:
    try:
        return str(json.loads((path / "config.json").read_text()).get("model_type", ""))
    except (OSError, ValueError, AttributeError) as e:
        raise CheckpointError(f"{path / 'config.json'} is not a readable JSON object ({e})") from e


def _from_state(state: dict[str, torch.Tensor], path: Path) -> tuple[SamModel, Architecture]:
    """Build the model a transformers-layout state dict's shapes describe (SamModel or HQSamModel) and load it."""
    try:
        arch = hq_architecture(state) if is_hq_layout(state) else mobile_sam_architecture(state) \
            if is_mobile_sam_layout(state) else sam2_architecture(state) if is_sam2_layout(state) else infer_architecture(state)
    except CheckpointError as e:
        raise CheckpointError(f"{path}: {e}") from e
    model = _build(arch)
    load_state(model, state, path)
    return model.eval(), arch


def load_checkpoint(path: str | Path) -> tuple[SamModel, Architecture]:
    """Read a SAM checkpoint on the CPU: a HF directory, Meta's `.pth`, a safetensors or torch state dict.

    Returns:
        the SamModel (eval mode, float32 unless the HF directory says otherwise) and the architecture found.

    Raises:
        CheckpointError: missing, truncated or unrecognised file (the message names it and what was expected).
    """
    path = Path(path).expanduser()
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist; give a Meta sam_vit_*.pth, a .safetensors file or "
                              "a Hugging Face SamModel directory")
    if path.is_dir():
        return _load_hf_dir(path)
    state = _read_state(path)
    if is_mobile_sam_official(state):  # before Meta's: its keys start with image_encoder. too
        state = convert_mobile_sam_state_dict(state)
    elif is_sam2_meta_layout(state):
        state = convert_sam2_state_dict(state)
    elif is_meta_layout(state) and is_hq_layout(state):
        state = convert_hq_state_dict(state)
    elif is_meta_layout(state):
        state = convert_meta_state_dict(state)
    elif not any(k.startswith("vision_encoder.") for k in state):
        raise CheckpointError(f"{path} is not a SAM checkpoint: its {len(state)} tensors have neither Meta's "
                              f"(image_encoder.*, SAM 2's image_encoder.trunk.*) nor transformers' (vision_encoder.*) names, e.g. {list(state)[:3]}")
    return _from_state(_fill_tied(state), path)


def _weight_files(path: Path) -> list[Path]:
    return sorted(p for p in path.iterdir() if p.is_file()) if path.is_dir() else [path]


def load_model(name_or_path: str | os.PathLike, *, adapter: str | os.PathLike | dict[str, Any] | None = None,
               device: str | torch.device = "cpu", allow_random: bool = False,
               weights_dir: str | Path | None = None, seed: int = 0) -> LoadedModel:
    """Load a model by registry name or checkpoint path.

    Args:
        name_or_path: `sam-tiny` (shipped weights), `sam-vit-b/l/h` (found in `weights_dir`), `random:<name>` or
            `sam-tiny-random` (random init), a path (Meta .pth, .safetensors, HF directory), or a fine-tune run
            folder (its base with the run's adapter and depth head active).
        adapter: a PEFT adapter directory (loaded and made active), or {name: directory} for several (the first is
            made active).
        device: torch device to put the model on.
        allow_random: when the named model's weights are missing, build it with random weights (labelled `random`)
            instead of raising.
        weights_dir: folder searched for real SAM checkpoints by name.
        seed: seed of random init.

    Raises:
        CheckpointError: the weights are missing or unreadable (the message says how to get them).
        ModelError: unknown name.
    """
    key = str(name_or_path)
    run = Path(key).expanduser()
    if is_run_folder(run):
        return _load_run_dir(run, device=device, weights_dir=weights_dir)
    if key.startswith(RANDOM_PREFIX) or key == f"{EMBEDDED}-random":
        handle = random_model(key[len(RANDOM_PREFIX):] if key.startswith(RANDOM_PREFIX) else EMBEDDED, seed=seed,
                              device=device)
    elif key in MODELS:
        path = weights_path(key) if key == EMBEDDED else find_weights(key, weights_dir)
        if path is None or not path.exists():
            if allow_random:
                handle = random_model(key, seed=seed, device=device)
            elif key == EMBEDDED:
                raise CheckpointError(
                    f"the embedded sam-tiny weights ({weights_path(key)}) are missing: train them with "
                    "`python -m backend.training.pretrain`, check out the repo with its weights, or pass "
                    "allow_random=True / use `random:sam-tiny` for a random-init model"
                )
            else:
                raise CheckpointError(
                    f"no local weights for {key}{f' in {weights_dir}' if weights_dir else ''}: weights cannot be "
                    f"downloaded here, so pass the path of the released {META_FILES[key]}*.pt(h) or of a Hugging Face "
                    f"directory ({HF_DIRS[key]}) - or use `random:{key}` for a random-init model")
        else:
            handle = _from_path(path, device=device, kind="embedded" if key == EMBEDDED else "real")
    elif Path(key).expanduser().exists() or any(s in key for s in ("/", os.sep, ".pth", ".safetensors")):
        handle = _from_path(Path(key).expanduser(), device=device, kind="real")
    else:
        raise ModelError(f"unknown model {key!r}: use one of {', '.join(MODELS)}, `random:<name>`, or a checkpoint "
                         "path (Meta .pth, .safetensors, Hugging Face directory)")
    if adapter is not None:
        adapters = adapter if isinstance(adapter, dict) else {None: adapter}
        names = [handle.load_adapter(p, name=n) for n, p in adapters.items()]
        handle.set_adapter(names[0])
    return handle


def _load_run_dir(run: Path, *, device: str | torch.device, weights_dir: str | Path | None) -> LoadedModel:
    """A fine-tune run folder: its base model with the run's adapter (and depth head) active."""
    spec = read_run_model(run)
    handle = load_model(spec.base, device=device, weights_dir=weights_dir, seed=spec.base_seed)
    if spec.image_size is not None and spec.image_size != handle.image_size:
        handle = at_input_size_handle(handle, spec.image_size)
    name = attach_run(handle, run)
    handle.set_adapter(name)
    if spec.depth.enabled:
        handle.active_fusion = name
    return handle


def at_input_size_handle(handle: LoadedModel, image_size: int) -> LoadedModel:
    """A fresh `LoadedModel` of the same base weights run at `image_size` px (`backend.models.resize.at_input_size`);
    its model_id says the size, so embeddings of the two sizes are never mixed in a cache."""
    import dataclasses

    from backend.models.resize import at_input_size

    base = at_input_size(handle.base, image_size)
    return LoadedModel(base, handle.info, spec=dataclasses.replace(handle.spec, image_size=image_size),
                       model_id=f"{handle.model_id}@{image_size}px")


def load_depth_head(root: str | Path, depth: DepthConfig, embed_dim: int) -> DepthFusion:
    """The run's trained `DepthFusion` (eval mode) on an embedding of `embed_dim` channels.

    `CheckpointError` when depth_head.safetensors is missing or does not fit `depth`."""
    path = RunPaths(Path(root)).depth_head
    if not path.exists():
        raise CheckpointError(f"{path} is missing although the run fuses depth")
    fusion = DepthFusion.from_config(embed_dim, depth)
    try:
        fusion.load_state_dict(load_file(str(path)), strict=True)
    except Exception as e:  # safetensors and load_state_dict raise several types
        raise CheckpointError(f"{path} does not fit the run's depth config ({e})") from e
    return fusion.eval()


def attach_run(handle: LoadedModel, root: str | Path, *, name: str | None = None) -> str:
    """Attach a finished run to a predictor's `LoadedModel` (backend.models.loading.load_model): its PEFT adapter
    and, for depth runs, its fusion head, both under `name` (default: the run folder name). Returns the name.

    Use `SamPredictor(handle, adapter=name, embedding_transform=name if depth else None)`. Only the PEFT methods
    can be attached (bottleneck adapter / full fine-tuning change the base: use `backend.training.run.load_run` for those).
    The handle must hold the run's base weights (`ModelError` when it visibly does not).
    """
    paths = RunPaths(Path(root))
    run = read_run_model(root)
    name = name or paths.root.name
    if run.adapter.method not in PEFT_METHODS:
        raise ModelError(f"run {paths.root.name} uses {run.adapter.method!r}, which is not a PEFT adapter; load it "
                         "with backend.training.run.load_run instead")
    if run.image_size is not None and run.image_size != handle.image_size:
        raise ModelError(f"run {paths.root.name} was trained at a {run.image_size} px input but the model runs at "
                         f"{handle.image_size} px: load the run folder itself (load_model(<run folder>)), which "
                         "builds its base at the run's size")
    expected = f"random:{run.model}:seed{run.base_seed}" if run.weights == "random" else None
    if getattr(handle.info, "name", run.model) != run.model or (expected and handle.model_id.removesuffix(f"@{handle.image_size}px") != expected):
        raise ModelError(f"run {paths.root.name} was trained on {expected or run.model} ({run.weights} weights) but the "
                         f"model is {handle.model_id}: load that base model first")
    handle.load_adapter(paths.adapter, name=name)
    if run.depth.enabled:
        channels = int(handle.base.config.vision_config.output_channels)
        handle.add_fusion(name, load_depth_head(root, run.depth, channels))
    return name


def _from_path(path: Path, *, device: str | torch.device, kind: str) -> LoadedModel:
    model, arch = load_checkpoint(path)
    embedded = kind == "embedded"
    model.repsam_pretrained = True  # type: ignore[attr-defined]
    name = arch.registry_name or "custom"
    info = ModelInfo(name=name, kind=kind, source=str(path), size=arch.size_label,
                     metrics=embedded_metrics(name) if embedded else None)
    model_id = f"{name}:{_fingerprint(*_weight_files(path))}"
    return LoadedModel(model.to(device), info, spec=arch.spec, model_id=model_id)

"""A loaded SAM: one base `SamModel` plus named PEFT adapters and depth-fusion heads, switchable without reloading.

The base is loaded once. PEFT injects its adapter layers into that same module tree (a `PeftModel` wraps it), so
`using(adapter)` only flips which adapter is active (`set_adapter(name)`) or turns them all off for zero-shot
(`disable_adapter()`). Depth-fusion heads are separate modules applied to the image embedding before the mask
decoder (`embedding_transform(fusion)`). Every switch and forward pass happens under one lock, so predictors on
different threads (the UI, a prefetch thread) can share one handle safely.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn
from transformers import SamModel

from backend.errors import CheckpointError, ModelError
from backend.models.preprocess import prepare_depth
from backend.models.refine import GuidedRefineConfig
from backend.models.registry import ModelSpec

__all__ = ["ModelInfo", "LoadedModel", "EmbeddingTransform", "FusionTransform", "KINDS"]

KINDS = ("embedded", "real", "random")
EmbeddingTransform = Callable[[torch.Tensor, Any], torch.Tensor]
"""(image_embeddings float[1, C, h, w], frame RGBDFrame | None) -> float[1, C, h, w]; its cache id is its
`cache_id` attribute when it has one."""


@dataclass(frozen=True)
class ModelInfo:
    """What a loaded model is, for display and for run records.

    Args:
        name: registry name (`sam-tiny`, `sam-vit-b`, ...) or `custom`.
        kind: `embedded` (weights shipped in the repo), `real` (a user's checkpoint) or `random` (random init).
        source: where the weights came from (a path, or `random init (seed=0)`).
        size: architecture label (`sam-vit-b`, or `custom (ViT 2 blocks, width 64, 128 px)`).
        metrics: measured metrics of the shipped weights (their card), else None.
    """

    name: str
    kind: str
    source: str
    size: str
    metrics: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"ModelInfo.kind must be one of {KINDS}, got {self.kind!r}")

    @property
    def pretrained(self) -> bool:
        return self.kind != "random"

    @property
    def label(self) -> str:
        """The name to show: random-init models say so."""
        return f"{self.name} [random init, not pretrained]" if self.kind == "random" else self.name

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "pretrained": self.pretrained, "label": self.label}


class FusionTransform:
    """Applies a depth-fusion head `fuse(embeddings [B,C,h,w], depth [B,1,S,S]) -> [B,C,h,w]` to an embedding.

    Depth comes from the frame (`prepare_depth`); a plain RGB image (no frame) has no depth and is an error.
    """

    def __init__(self, name: str, head: nn.Module, image_size: int, version: int) -> None:
        self.name, self.head, self.image_size = name, head, image_size
        self.cache_id = f"fusion:{name}#v{version}"

    def __call__(self, embeddings: torch.Tensor, frame: Any) -> torch.Tensor:
        depth = getattr(frame, "depth", None)
        if depth is None:
            raise ModelError(f"depth-fusion head {self.name!r} needs an RGBDFrame with depth, got a plain RGB image")
        d = prepare_depth(depth, self.image_size).to(embeddings.device, embeddings.dtype)
        fuse = getattr(self.head, "fuse", self.head)
        return fuse(embeddings, d)


@dataclass
class _Versions:
    versions: dict[str, int] = field(default_factory=dict)

    def bump(self, name: str) -> int:
        self.versions[name] = self.versions.get(name, 0) + 1
        return self.versions[name]


class LoadedModel:
    """A base SamModel with optional named PEFT adapters and depth-fusion heads.

    Args:
        base: the transformers SamModel (kept in eval mode here; training code may toggle it).
        info: what it is (`kind` says whether it is random-init).
        spec: its architecture (registered or custom); model_id: stable id of the base weights (cache key).
    """

    def __init__(self, base: SamModel, info: ModelInfo, *, spec: ModelSpec, model_id: str) -> None:
        self.base = base.eval()
        self.info = info
        self.spec = spec
        self.model_id = model_id
        self.lock = threading.RLock()
        self._peft: Any = None
        self._fusions: dict[str, nn.Module] = {}
        self._adapter_versions = _Versions()
        self._fusion_versions = _Versions()
        self._active: str | None = None
        self.active_fusion: str | None = None  # fusion head a predictor uses when not told otherwise

    def __repr__(self) -> str:
        return f"LoadedModel({self.info.label!r}, size={self.info.size!r}, adapters={self.adapters})"

    # ---- geometry ---------------------------------------------------------------------------------------------
    @property
    def image_size(self) -> int:
        """Side of the square model input, pixels."""
        own = getattr(self.base, "input_size", None)  # SAM 2 (backend.models.sam2_model.Sam2ImageModel)
        return int(own) if own is not None else int(self.base.config.vision_config.image_size)

    @property
    def square_input(self) -> bool:
        """The image is resized to a square (SAM 2) instead of longest side + padding (SAM)."""
        return bool(getattr(self.base, "square_input", False))

    @property
    def embedding_grid(self) -> int:
        """Side of the image-embedding grid (tokens)."""
        own = getattr(self.base, "embedding_grid", None)
        return int(own) if own is not None else int(self.base.config.prompt_encoder_config.image_embedding_size)

    @property
    def output_channels(self) -> int:
        """Channels of the model's plain image embedding (what an embedding transform such as depth fusion takes)."""
        own = getattr(self.base, "output_channels", None)
        return int(own) if own is not None else int(self.base.config.vision_config.output_channels)

    @property
    def embedding_channels(self) -> int:
        """Channels of the cached image embedding: the encoder's output, plus HQ-SAM's early ViT features
        (`backend.models.hq_sam.HQSamModel`)."""
        own = getattr(self.base, "embedding_channels", None)
        return int(own) if own is not None else int(self.base.config.vision_config.output_channels)

    @property
    def mask_refine(self) -> GuidedRefineConfig | None:
        """The default edge-aware mask upscale of this architecture (`backend.models.refine`), or None."""
        return self.spec.mask_refine

    @property
    def low_res_size(self) -> int:
        """Side of the decoder's low-res mask logits (4x the grid: 256 for real SAM, 192 for sam-tiny at 384 px)."""
        return 4 * self.embedding_grid

    @property
    def device(self) -> torch.device:
        return next(self.base.parameters()).device

    @property
    def dtype(self) -> torch.dtype:
        return next(self.base.parameters()).dtype

    # ---- adapters ---------------------------------------------------------------------------------------------
    @property
    def peft(self) -> Any:
        """The `PeftModel` wrapping the base, or None before the first adapter."""
        return self._peft

    @property
    def adapters(self) -> list[str]:
        return [] if self._peft is None else sorted(self._peft.peft_config)

    @property
    def fusions(self) -> list[str]:
        return sorted(self._fusions)

    @property
    def active_adapter(self) -> str | None:
        """The adapter predictors use unless they pin one; None = zero-shot base."""
        return self._active

    def set_adapter(self, name: str | None) -> None:
        """Make `name` (or None for the zero-shot base) the default adapter of predictors on this model."""
        self._check_adapter(name)
        self._active = name

    def _check_adapter(self, name: str | None) -> None:
        if name is not None and name not in self.adapters:
            raise ModelError(f"no adapter named {name!r} on {self.info.label}; loaded adapters: {self.adapters or 'none'}"
                             " (add one with add_adapter/load_adapter)")

    def add_adapter(self, name: str, config: Any) -> None:
        """Attach a fresh PEFT adapter `name` built from a `peft.PeftConfig` (replacing one of that name)."""
        from peft import get_peft_model

        with self.lock:
            if self._peft is None:
                self._peft = get_peft_model(self.base, config, adapter_name=name)
            else:
                if name in self._peft.peft_config:
                    self._peft.delete_adapter(name)
                self._peft.add_adapter(name, config)
            self._adapter_versions.bump(name)
            self.base.eval()

    def load_adapter(self, path: str | Path, *, name: str | None = None) -> str:
        """Load a saved PEFT adapter directory (`save_pretrained` output) under `name` (default: the folder name)."""
        from peft import PeftModel

        path = Path(path)
        name = name or path.name
        if not (path / "adapter_config.json").exists():
            raise CheckpointError(f"{path} is not a PEFT adapter directory (no adapter_config.json); "
                                  "point at the folder an adapter was saved to with save_pretrained()")
        from backend.models.preflight import check_adapter_dir

        check_adapter_dir(path)  # declared ranks against a sane limit and the stored weights, before PEFT allocates
        with self.lock:
            try:
                if self._peft is None:
                    self._peft = PeftModel.from_pretrained(self.base, str(path), adapter_name=name)
                else:
                    if name in self._peft.peft_config:
                        self._peft.delete_adapter(name)
                    self._peft.load_adapter(str(path), adapter_name=name)
            except (OSError, ValueError, RuntimeError, KeyError) as e:
                raise CheckpointError(f"could not load the adapter in {path} onto {self.info.label}: {e}") from e
            self._adapter_versions.bump(name)
            self.base.eval()
        return name

    def add_fusion(self, name: str, head: nn.Module) -> None:
        """Attach a depth-fusion head (an nn.Module with `fuse(embeddings, depth)`) under `name`."""
        if not isinstance(head, nn.Module):
            raise ModelError(f"a depth-fusion head must be an nn.Module, got {type(head).__name__}")
        with self.lock:
            self._fusions[name] = head.to(self.device).eval()
            self._fusion_versions.bump(name)

    def embedding_transform(self, fusion: str | None) -> FusionTransform | None:
        """The transform applying fusion head `fusion` to embeddings (None -> None)."""
        if fusion is None:
            return None
        if fusion not in self._fusions:
            raise ModelError(f"no depth-fusion head named {fusion!r}; attached: {self.fusions or 'none'}")
        return FusionTransform(fusion, self._fusions[fusion], self.image_size, self._fusion_versions.versions[fusion])

    def adapter_id(self, adapter: str | None) -> str:
        """Cache id of the encoder state under `adapter` (changes whenever that adapter is (re)loaded)."""
        self._check_adapter(adapter)
        return "base" if adapter is None else f"{adapter}#v{self._adapter_versions.versions.get(adapter, 0)}"

    @contextmanager
    def using(self, adapter: str | None) -> Iterator[SamModel]:
        """Hold the lock with `adapter` active (None: all adapters off, zero-shot) and yield the SamModel to call."""
        self._check_adapter(adapter)
        with self.lock:
            if self._peft is None:
                yield self.base
            elif adapter is None:
                with self._peft.disable_adapter():
                    yield self.base
            else:
                self._peft.set_adapter(adapter)
                yield self.base

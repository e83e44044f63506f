"""The registry of adaptation methods: one file per method in this package, each registering one `Method`.

    from backend.models.methods import get_method
    m = get_method("lora")          # the Method object; ConfigError naming the choices for an unknown name
    m.attach(model, cfg, total_steps=100)

A method owns everything that differs between methods: how it attaches to SAM's image encoder (its PEFT config or
its own module), which parameters train, its encoder parameter count and size knob (budget matching), its extra
loss and after-step hook, what a checkpoint must keep of it, how it saves / loads a run's adapter/ folder, and
whether it can be attached to a predictor or exported. The trainer, model building and export call these hooks;
nothing outside this package dispatches on a method's name (tests/test_layering.py checks it).

Torch-free on purpose: configs are validated at job-submit time without torch, so a method file imports torch,
PEFT and its own modules inside its hooks only (tests/backend/models/test_method_registry.py checks it).
Adding a method is one file here (docs/models.md, "Adding a method").
"""

from __future__ import annotations

import importlib
import pkgutil
from typing import TYPE_CHECKING, Any, ClassVar

from backend.errors import ConfigError

if TYPE_CHECKING:  # `AdapterConfig` in the hints is backend.models.adapter_config's, which imports this registry
    from pathlib import Path

    from torch import Tensor, nn

__all__ = ["Method", "register", "get_method", "method_names", "METHODS", "PEFT_METHODS"]

Shapes = list[list[tuple[int, int]]]  # per block, (in_features, out_features) of each targeted attention Linear


class Method:
    """One adaptation method of SAM's image encoder. Subclass it in one file of this package and `register` it.

    Class attributes (what the study, the studio and export read; defaults are those of an encoder adapter):
        name: the `AdapterConfig.method` string (unique). label: its name in tables and the studio.
        order: position in METHODS (lower first).
        trains: trains anything (False: zero-shot, a run of 0 steps).
        adapts_encoder: adds or trains encoder weights (False: zero-shot, decoder-only).
        peft: built through the PEFT library (its adapter/ folder loads with `PeftModel.from_pretrained`, a
            predictor can attach it by name and export merges it into SAM's weights).
        size_field: the AdapterConfig field that sets its encoder size (budget matching), or None.
        budget_matched: the study matches it to the RepSAM plan's encoder budget (else it runs at its own size).
        rank_plan: its per-block ranks come from a CKA `RankPlan` (RepSAM).
        high_lr: trains so few parameters that its paper uses a far larger lr (VeRA: the study's own lr grid).
        all_weights: trains every weight (full fine-tuning: memory estimates are lower bounds).
        in_studio: offered in the studio's fine-tune form.
        vit_only: hooks into SAM's plain ViT (`vision_encoder.layers`, its patch embedding): refused on staged
            encoders (SAM 2's Hiera, MobileSAM's TinyViT), whose blocks change width by stage.
    """

    name: ClassVar[str] = ""
    label: ClassVar[str] = ""
    order: ClassVar[int] = 100
    trains: ClassVar[bool] = True
    adapts_encoder: ClassVar[bool] = True
    peft: ClassVar[bool] = False
    size_field: ClassVar[str | None] = None
    budget_matched: ClassVar[bool] = False
    rank_plan: ClassVar[bool] = False
    high_lr: ClassVar[bool] = False
    all_weights: ClassVar[bool] = False
    in_studio: ClassVar[bool] = True
    vit_only: ClassVar[bool] = False

    def check(self, cfg: AdapterConfig) -> None:
        """Method-specific validation of a config (torch-free; `ConfigError` naming the field)."""

    def attach(self, model: nn.Module, cfg: AdapterConfig, *, total_steps: int) -> nn.Module:
        """Attach the method to a frozen base SamModel (every parameter requires_grad=False on entry, the torch seed
        already set) and mark what trains; returns the model to train (may wrap `model`)."""
        raise NotImplementedError(f"method {self.name!r} does not implement attach()")

    def encoder_params(self, cfg: AdapterConfig, shapes: Shapes) -> int:
        """Exact trainable encoder parameters of `cfg` on modules of `shapes` (`module_shapes`), from shapes alone."""
        raise ConfigError(f"method {self.name!r} has no adapter budget: count the model's parameters instead")

    def sized(self, base: AdapterConfig, value: int) -> AdapterConfig:
        """`base` with the size knob (`size_field`) set to `value` (budget matching)."""
        from dataclasses import replace

        if self.size_field is None:
            raise ConfigError(f"match_budget: method {self.name!r} has no single size knob; use one of "
                              f"{tuple(m for m in METHODS if get_method(m).size_field)}")
        return replace(base, method=self.name, **{self.size_field: value})

    def budget_params(self, cfg: AdapterConfig, shapes: Shapes) -> int:
        """The count budget matching compares with the budget (default: `encoder_params`)."""
        return self.encoder_params(cfg, shapes)

    def max_size(self, shapes: Shapes) -> int | None:
        """The largest value of the size knob on these layers (None: unbounded)."""
        return None

    def extra_loss(self, model: nn.Module, cfg: AdapterConfig) -> tuple[Tensor, dict[str, float]] | None:
        """A term added to the training loss (weighted already) and its stats, or None."""
        return None

    def after_step(self, model: nn.Module, step: int) -> None:
        """Called after `optimizer.step()`, before `zero_grad()` (e.g. AdaLoRA's budget update)."""

    def checkpoint_state(self, model: nn.Module) -> dict[str, Any] | None:
        """What an exact resume needs beyond the trainable weights and the optimizer (None: nothing)."""
        return None

    def restore_state(self, model: nn.Module, state: dict[str, Any] | None, device: Any) -> None:
        """Put back `checkpoint_state`'s output."""

    def save(self, model: nn.Module, cfg: AdapterConfig, directory: Path) -> Path | None:
        """Write what the method trained into `directory` (a run's adapter/); None when nothing trained."""
        raise NotImplementedError(f"method {self.name!r} does not implement save()")

    def load(self, base: nn.Module, cfg: AdapterConfig, directory: Path) -> nn.Module:
        """Attach what `save` wrote to a fresh base SamModel (consumed); returns the model (eval mode is set after)."""
        raise NotImplementedError(f"method {self.name!r} does not implement load()")


_REGISTRY: dict[str, Method] = {}


def register(method: Method) -> Method:
    """Add `method` to the registry (a method file calls it once, at import). `ConfigError` for a taken name."""
    if not method.name or not method.label:
        raise ConfigError(f"{type(method).__name__}: a Method needs a name and a label")
    old = _REGISTRY.get(method.name)
    if old is not None and type(old) is not type(method):
        raise ConfigError(f"method {method.name!r} is already registered by {type(old).__module__}")
    _REGISTRY[method.name] = method
    return method


def _discover() -> None:
    for info in pkgutil.iter_modules(__path__):
        if not info.ispkg and not info.name.startswith("_"):
            importlib.import_module(f"{__name__}.{info.name}")


def method_names() -> tuple[str, ...]:
    """Every registered method's name, in `order` (methods registered later, e.g. by a test, included)."""
    return tuple(m.name for m in sorted(_REGISTRY.values(), key=lambda m: (m.order, m.name)))


def get_method(name: str) -> Method:
    """The registered `Method` called `name`; `ConfigError` naming the choices when there is none."""
    m = _REGISTRY.get(name) if isinstance(name, str) else None
    if m is None:
        raise ConfigError(f"unknown adaptation method {name!r}: choose one of {method_names()}")
    return m


_discover()
METHODS = method_names()  # the shipped methods (the files of this package)
PEFT_METHODS = tuple(n for n in METHODS if get_method(n).peft)

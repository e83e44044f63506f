"""What several methods share: `PeftMethod` (a method built through PEFT: attach, save, load), PEFT's helpers
(target regexes, module shapes, the version check), and the safetensors files and mask-decoder training of the
methods PEFT lacks. Not a method itself (it registers none).

Torch-free at import, like every file of this package: torch, PEFT and safetensors are imported in the functions.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import TYPE_CHECKING

from backend.models.methods import Method, Shapes

if TYPE_CHECKING:
    from peft import PeftConfig
    from torch import Tensor, nn

    from backend.models.adapter_config import AdapterConfig

__all__ = ["PeftMethod", "PEFT_MIN_VERSION", "require_peft", "block_key", "target_regex", "module_shapes", "sam_model",
           "train_decoder", "save_tensors", "load_tensors"]

PEFT_MIN_VERSION = "0.15"  # older PEFT matches rank_pattern / alpha_pattern keys differently (RepSAM's ranks)


def require_peft(version: str | None = None) -> None:
    """Raise `ModelError` when the installed PEFT (or `version`) is older than PEFT_MIN_VERSION.

    Before 0.15 PEFT keyed `rank_pattern` by a different match rule, so RepSAM's per-block ranks could silently
    fall back to the default rank; the run would be mislabelled rather than fail."""
    from packaging.version import Version

    from backend.errors import ModelError

    if version is None:
        import peft

        version = peft.__version__
    if Version(version) < Version(PEFT_MIN_VERSION):
        raise ModelError(f"peft {version} is installed but RepSAM Studio needs peft>={PEFT_MIN_VERSION} (older "
                         f"versions key rank_pattern differently): pip install 'peft>={PEFT_MIN_VERSION}'")


def block_key(i: int, targets: tuple[str, ...]) -> str:
    """The PEFT pattern key of block `i`'s targeted attention projections (SAM's ViT or SAM 2's Hiera)."""
    from backend.models.targets import block_pattern

    return block_pattern(i, targets)


def target_regex(targets: tuple[str, ...] = ("qkv", "proj"), blocks: list[int] | None = None) -> str:
    """A PEFT `target_modules` regex (full match) for the attention projections of `blocks` (None = all)."""
    from backend.models.targets import targets_pattern

    return targets_pattern(targets, blocks)


def sam_model(model: nn.Module) -> nn.Module:
    """The underlying transformers SamModel of an adapted model (PeftModel or plain)."""
    from peft import PeftModel

    return model.get_base_model() if isinstance(model, PeftModel) else model


def module_shapes(model: nn.Module, targets: tuple[str, ...] = ("qkv", "proj")) -> Shapes:
    """Per block, the (in_features, out_features) of each targeted Linear of a (base) SamModel or SAM 2 model (a
    Hiera stage's first block reads the previous stage's width)."""
    from backend.models.targets import encoder_blocks

    def linear(m: nn.Module) -> nn.Module:
        return m.base_layer if hasattr(m, "base_layer") else m  # PEFT-wrapped or plain

    out = []
    for layer in encoder_blocks(sam_model(model)):
        mods = [linear(getattr(layer.attn, t)) for t in targets]
        out.append([(m.in_features, m.out_features) for m in mods])
    return out


def train_decoder(model: nn.Module, cfg: AdapterConfig | None = None) -> None:
    """Mark the mask decoder's weights trainable (always when `cfg` is None, else when `cfg.train_decoder`)."""
    if cfg is None or cfg.train_decoder:
        for p in model.mask_decoder.parameters():
            p.requires_grad_(True)


def save_tensors(state: dict[str, Tensor], path: Path) -> None:
    """Write `state` as one safetensors file, atomically (temp file then rename)."""
    from safetensors.torch import save

    from backend.data.imageio import atomic_write_bytes

    atomic_write_bytes(path, save({k: v.detach().cpu().contiguous().clone() for k, v in state.items()}))


def load_tensors(path: Path) -> dict[str, Tensor]:
    """Read a safetensors file; `CheckpointError` when it is missing or unreadable."""
    from safetensors.torch import load_file

    from backend.errors import CheckpointError

    if not path.exists():
        raise CheckpointError(f"{path} is missing: the run folder is incomplete (re-run or re-export the run)")
    try:
        return load_file(str(path))
    except Exception as e:  # safetensors raises several types for corrupt files
        raise CheckpointError(f"{path} is not a readable safetensors file ({e})") from e


class PeftMethod(Method):
    """A method built through the PEFT library on the encoder's `attn.qkv` / `attn.proj` (cfg.targets) of every
    block, the mask decoder in `modules_to_save`. A subclass gives `peft_config` (and its parameter count)."""

    peft = True

    def peft_config(self, cfg: AdapterConfig, *, blocks: int, total_steps: int, shapes: Shapes) -> PeftConfig:
        """The PEFT config of `cfg` on a model of `blocks` blocks whose targeted layers have `shapes`."""
        raise NotImplementedError

    def attach(self, model: nn.Module, cfg: AdapterConfig, *, total_steps: int) -> nn.Module:
        from peft import get_peft_model

        require_peft()
        shapes = module_shapes(model, tuple(cfg.targets))
        return get_peft_model(model, self.peft_config(cfg, blocks=len(shapes), total_steps=total_steps, shapes=shapes))

    def save(self, model: nn.Module, cfg: AdapterConfig, directory: Path) -> Path:
        """`save_pretrained` (adapter_config.json + adapter_model.safetensors, loadable by plain
        `PeftModel.from_pretrained`), written to a sibling temp folder and moved in file by file."""
        directory.mkdir(parents=True, exist_ok=True)
        tmp = directory.with_name(directory.name + ".tmp")
        model.save_pretrained(str(tmp))
        for f in tmp.iterdir():  # per-file atomic replace into the final folder
            f.replace(directory / f.name)
        tmp.rmdir()
        return directory

    def load(self, base: nn.Module, cfg: AdapterConfig, directory: Path) -> nn.Module:
        from peft import PeftModel

        from backend.errors import CheckpointError

        if not (directory / "adapter_config.json").exists():
            raise CheckpointError(f"{directory} has no adapter_config.json: not a PEFT adapter folder")
        with warnings.catch_warnings():
            # AdaLoRA saves its pruned ranks as rank_pattern keys "<module>.lora_E"; PEFT resizes the modules by them
            # on load, but first warns that those keys name no module (they name a parameter): not a problem
            warnings.filterwarnings("ignore", message="The following rank_pattern keys did not match",
                                    category=RuntimeWarning)
            return PeftModel.from_pretrained(base, str(directory))

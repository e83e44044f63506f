"""Confining the model names of a job's config: registry names as they are, every other name a path under a root.

A name that is not in the registry is a path, whatever it looks like (`~root`, `outside.safetensors`, `../x`):
it resolves (relative names under the first root) and must land inside one of the allowed roots, so a job
never loads a model from the worker's current folder, a home folder or anywhere else it was not given.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from backend.errors import ModelError
from backend.paths import resolve_inside

__all__ = ["SHIPPED_WEIGHTS", "is_registry_name", "confine_model", "check_model_path", "model_roots"]

SHIPPED_WEIGHTS = Path(__file__).resolve().parent / "weights"  # the weights and adapters shipped with the repo
_RANDOM_PREFIX = "random:"  # as `backend.models.loading.RANDOM_PREFIX` (kept light: no torch here)


def is_registry_name(name: str) -> bool:
    """True for `sam-tiny`, `sam-vit-b/l/h`, `random:<registry name>` and `sam-tiny-random`."""
    from backend.models.registry import MODELS

    base = name[len(_RANDOM_PREFIX):] if name.startswith(_RANDOM_PREFIX) else name
    return base in MODELS or name == "sam-tiny-random"


def model_roots(workspace: str | Path, extra: Sequence[str | Path] = ()) -> list[Path]:
    """The roots a job's model paths may point into: the workspace (its runs), the shipped weights, `extra`."""
    return [Path(workspace), SHIPPED_WEIGHTS, *(Path(r) for r in extra)]


def confine_model(name: str, roots: Sequence[str | Path], *, what: str = "model") -> str:
    """A job config's model name, checked: a registry name unchanged, any other name an absolute path in `roots`.

    Args:
        name: as submitted (`sam-tiny`, a run folder, a checkpoint path).
        roots: allowed folders (`model_roots(ctx.workspace, ctx.model_roots)`); relative names resolve under the
            first.
        what: what the name is, for the error ("model", "run to compare").

    Raises:
        PathOutsideRootError: the name is no registry name and resolves outside every root.
        ModelError: it resolves inside but nothing is there (checked before the job writes anything).
    """
    if is_registry_name(name):
        return name
    path = resolve_inside(name, [Path(r) for r in roots], what=what)
    if not path.exists():
        from backend.models.registry import MODELS

        raise ModelError(f"{what} {name!r} is neither a registry name ({', '.join(MODELS)}, random:<name>) nor an "
                         f"existing run folder or checkpoint: {path} does not exist")
    return str(path)


def check_model_path(name: str, roots: Sequence[str | Path], *, what: str = "model") -> None:
    """Require the file `load_model(name)` would open (relative to this process's folder) to lie in `roots`.

    For configs whose model names are also their labels (the grasping rows): the name is kept, only checked.

    Raises:
        PathOutsideRootError: the name is no registry name and what it names lies outside every root.
    """
    if is_registry_name(name):
        return
    here = Path(name).expanduser().resolve()
    resolve_inside(here, [Path(r) for r in roots], what=what)

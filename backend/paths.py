"""Confining user-typed paths to the configured data and workspace roots."""

from __future__ import annotations

from pathlib import Path

from backend.errors import PathOutsideRootError

__all__ = ["resolve_inside"]


def resolve_inside(path: str | Path, roots: list[Path] | tuple[Path, ...], *, what: str = "path") -> Path:
    """Resolve `path` (absolute, or relative to the first root) and require it to lie inside one of `roots`.

    Symlinks and `..` are resolved before the check, so neither can escape a root.

    Raises:
        PathOutsideRootError: naming the path and the allowed roots.
    """
    if not roots:
        raise PathOutsideRootError(f"no roots are configured, so the {what} {path} cannot be used")
    p = Path(path).expanduser()
    if not p.is_absolute():
        p = Path(roots[0]) / p
    p = p.resolve()
    for r in roots:
        r = Path(r).expanduser().resolve()
        if p == r or r in p.parents:
            return p
    allowed = ", ".join(str(Path(r).resolve()) for r in roots)
    raise PathOutsideRootError(
        f"the {what} {path} resolves to {p}, outside the allowed roots ({allowed}); "
        "put the data under --data-root or start the studio with a different --data-root/--workspace"
    )

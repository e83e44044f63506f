"""Confining user-typed paths to the configured data and workspace roots."""

from __future__ import annotations

import re
from pathlib import Path

from backend.errors import ConfigError, PathOutsideRootError

__all__ = ["resolve_inside", "check_name", "NAME_PATTERN"]

# A name a user gives to something a job or the studio writes (an evaluation, a report, a run, a session): one
# path component, never "." / "..", no separator, so `<root>/<kind>/<name>` always stays under `<root>/<kind>`.
NAME_PATTERN = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._+=-]{0,127}")


def check_name(value: object, *, field: str, allow_empty: bool = True) -> str:
    """Require `value` to be a plain folder/file name (letters, digits, `._+=-`, at most 128 characters).

    Args:
        value: the name as submitted (JSON).
        field: what names it in the error ("EvaluateJobConfig.name").
        allow_empty: accept "" (the caller derives a name then).

    Returns:
        The name.

    Raises:
        ConfigError: naming the field, the value and what a name may hold.
    """
    if isinstance(value, str) and ((allow_empty and value == "") or NAME_PATTERN.fullmatch(value)):
        return value
    raise ConfigError(f"{field} must be a plain name (letters, digits and ._+=-, at most 128 characters, not "
                      f"starting with '.' or '-', no '/'), got {value!r}: it names a folder inside the workspace")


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

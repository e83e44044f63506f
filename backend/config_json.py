"""The JSON round-trip every dataclass config shares (`to_dict` / `from_dict` / `to_json` / `from_json`).

Light on purpose (json + dataclasses only): job configs are imported at submit time without torch.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, fields
from pathlib import PurePath
from typing import Any, ClassVar

from backend.errors import ConfigError

__all__ = ["JsonConfig", "require", "require_int", "require_number", "require_str", "require_strings"]


def require(ok: bool, cls: str, name: str, msg: str) -> None:
    """Raise `ConfigError("<cls>.<name> <msg>")` unless `ok`: the validation line every config's `__post_init__` uses."""
    if not ok:
        raise ConfigError(f"{cls}.{name} {msg}")


def require_int(v: Any, cls: str, name: str, *, lo: int, hi: int, none_ok: bool = False) -> None:
    """`v` is an integer (not a bool, not 1.5) in [lo, hi] (or None when `none_ok`); else ConfigError naming the field."""
    if v is None and none_ok:
        return
    require(isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi, cls, name,
            f"must be an integer in [{lo}, {hi}]{' or null' if none_ok else ''}, got {v!r}")


def require_number(v: Any, cls: str, name: str, *, lo: float, hi: float, none_ok: bool = False) -> None:
    """`v` is a finite real number (not a bool) in [lo, hi] (or None when `none_ok`)."""
    if v is None and none_ok:
        return
    require(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and lo <= v <= hi, cls,
            name, f"must be a number in [{lo:g}, {hi:g}]{' or null' if none_ok else ''}, got {v!r}")


def require_str(v: Any, cls: str, name: str, *, empty_ok: bool = True, none_ok: bool = False,
                max_len: int = 4096) -> None:
    """`v` is a string of at most `max_len` characters (non-empty unless `empty_ok`; or None when `none_ok`)."""
    if v is None and none_ok:
        return
    require(isinstance(v, str) and len(v) <= max_len and (empty_ok or v != ""), cls, name,
            f"must be a{'' if empty_ok else ' non-empty'} string of at most {max_len} characters"
            f"{' or null' if none_ok else ''}, got {v!r}"[:400])


def require_strings(v: Any, cls: str, name: str, *, max_items: int, min_items: int = 0) -> tuple[str, ...]:
    """`v` is a list/tuple of `min_items`..`max_items` non-empty strings (a bare string is refused, not split into
    characters); returns it as a tuple."""
    require(isinstance(v, (list, tuple)) and min_items <= len(v) <= max_items
            and all(isinstance(x, str) and 0 < len(x) <= 4096 for x in v), cls, name,
            f"must be a list of {min_items} to {max_items} non-empty strings, got {v!r}"[:400])
    return tuple(v)


def _plain(v: Any) -> Any:
    """A path as its string in JSON (read back through the field's `__post_init__`); anything else is refused."""
    if isinstance(v, PurePath):
        return str(v)
    raise TypeError(f"{type(v).__name__} is not JSON serialisable")


class JsonConfig:
    """Mixin for dataclass configs.

    Class attributes (not dataclass fields):
        _nested: field name -> config class, for fields holding another config (read back from a dict).
        _tuples: fields that are tuples in Python (JSON gives lists back).

    Unknown fields and non-object JSON raise `ConfigError` naming the class, so a typo never passes silently.
    """

    _nested: ClassVar[dict[str, type]] = {}
    _tuples: ClassVar[tuple[str, ...]] = ()

    def to_dict(self) -> dict[str, Any]:
        d = json.loads(json.dumps(asdict(self), default=_plain))  # type: ignore[call-overload]
        for k in self._nested:  # a nested config writes itself (it may leave fields out, e.g. at their default)
            v = getattr(self, k)
            if isinstance(v, JsonConfig):
                d[k] = v.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]):
        if not isinstance(d, dict):
            raise ConfigError(f"{cls.__name__}: a config must be a JSON object, got {type(d).__name__}")
        known = {f.name for f in fields(cls)}  # type: ignore[arg-type]
        unknown = sorted(set(d) - known)
        if unknown:
            raise ConfigError(f"{cls.__name__}: unknown field(s) {unknown}; known fields: {sorted(known)}")
        kw = dict(d)
        for k in cls._tuples:
            if isinstance(kw.get(k), list):
                kw[k] = tuple(kw[k])
        for k, sub in cls._nested.items():
            if isinstance(kw.get(k), dict):
                kw[k] = sub.from_dict(kw[k])
        return cls(**kw)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1, sort_keys=True)

    @classmethod
    def from_json(cls, text: str):
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise ConfigError(f"{cls.__name__}: the config is not valid JSON ({e})") from e
        return cls.from_dict(d)

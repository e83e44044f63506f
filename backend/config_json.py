"""The JSON round-trip every dataclass config shares (`to_dict` / `from_dict` / `to_json` / `from_json`).

Light on purpose (json + dataclasses only): job configs are imported at submit time without torch.
"""

from __future__ import annotations

import json
from dataclasses import asdict, fields
from typing import Any, ClassVar

from backend.errors import ConfigError

__all__ = ["JsonConfig", "require"]


def require(ok: bool, cls: str, name: str, msg: str) -> None:
    """Raise `ConfigError("<cls>.<name> <msg>")` unless `ok`: the validation line every config's `__post_init__` uses."""
    if not ok:
        raise ConfigError(f"{cls}.{name} {msg}")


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
        return json.loads(json.dumps(asdict(self)))  # type: ignore[call-overload]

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

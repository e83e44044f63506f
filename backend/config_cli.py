"""Command-line flags generated from a dataclass config's fields: one flag per field, its type, default, choices
and help read from the field itself.

A field documents itself once, in `field(metadata={"help": ...})`; choices come from a `Literal[...]` annotation
(or `metadata={"choices": ...}`); a `bool` becomes `--name / --no-name`; a `tuple[...]` field is a repeatable
flag. A CLI that needs another name, parser or help for one field passes a `Flag` for it.

    parser = argparse.ArgumentParser()
    fields = add_config_flags(parser, FinetuneConfig, ["steps", "lr", "adapter.rank"],
                              flags={"adapter.rank": Flag("--rank", help="LoRA/DoRA rank")})
    values = config_values(parser.parse_args(), fields)     # {"steps": 200, "adapter": {"rank": 8}}

Light on purpose (argparse + dataclasses + typing only): CLIs build their parsers before importing torch.
"""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing
from collections.abc import Callable, Iterable, Mapping
from dataclasses import MISSING, dataclass
from typing import Any, Literal

__all__ = ["Flag", "FlagFields", "add_config_flags", "flag_fields", "config_values", "merge_values", "comma_ints",
           "field_help"]


_UNSET: Any = object()  # Flag.default not given


@dataclass(frozen=True)
class Flag:
    """A per-flag override of what `add_config_flags` derives from the field (None: derive it).

    Args:
        name: the flag (`--min-area` for the field `min_area_px`).
        aliases: further names of the same flag (`--color-topic` beside `--colour-topic`).
        help: help text (default: the field's `metadata["help"]`).
        type: parses one command-line string into the field's value.
        choices: allowed values (default: the field's `Literal` values or `metadata["choices"]`).
        metavar: the value's name in the usage line.
        required: the flag must be given.
        repeat: each use appends one value (default: True for tuple fields).
        default: the default shown and used when the flag is absent (default: the field's, or None when
            `add_config_flags(defaults=False)`).
    """

    name: str | None = None
    aliases: tuple[str, ...] = ()
    help: str | None = None
    type: Callable[[str], Any] | None = None
    choices: tuple[Any, ...] | None = None
    metavar: str | None = None
    required: bool = False
    repeat: bool | None = None
    default: Any = _UNSET


class FlagFields(dict):
    """dest -> dotted field path of the flags `add_config_flags` added; `repeated`: the dests of repeatable flags
    (None there always means "not given")."""

    def __init__(self) -> None:
        super().__init__()
        self.repeated: set[str] = set()


def comma_ints(text: str) -> tuple[int, ...]:
    """`"100,200"` -> (100, 200): a comma-separated list of integers (an `argparse` type)."""
    try:
        return tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from e


def _resolve(cls: type, path: str) -> tuple[dataclasses.Field, Any, Any]:
    """The field at dotted `path` under `cls`, its resolved annotation and its default (MISSING if none)."""
    *parents, leaf = path.split(".")
    for part in parents:
        cls = typing.get_type_hints(cls)[part]
    fs = {f.name: f for f in dataclasses.fields(cls)}
    if leaf not in fs:
        raise TypeError(f"{cls.__name__} has no field {leaf!r} (flag for {path!r})")
    f = fs[leaf]
    default = f.default if f.default is not MISSING else (
        f.default_factory() if f.default_factory is not MISSING else MISSING)
    return f, typing.get_type_hints(cls)[leaf], default


def _unwrap_optional(tp: Any) -> Any:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def field_help(cls: type, path: str) -> str:
    """The help of the field at dotted `path` (`metadata["help"]`; "" when it has none)."""
    return str(_resolve(cls, path)[0].metadata.get("help", ""))


def add_config_flags(parser: argparse.ArgumentParser | argparse._ArgumentGroup, cls: type,
                     paths: Iterable[str] | None = None, *, flags: Mapping[str, Flag] | None = None,
                     defaults: bool = True) -> FlagFields:
    """Add one flag per field of dataclass `cls` (or per dotted path into its nested configs) to `parser`.

    Args:
        parser: the parser (or argument group) the flags go to.
        cls: the dataclass config.
        paths: the fields, top-level names or dotted into nested dataclass fields (`"loss.edge_weight"`);
            default: every top-level field that is not itself a dataclass.
        flags: per-path overrides of the derived name, parser, help, choices...
        defaults: True: an absent flag takes the field's default (shown in the help); False: it stays None, so
            the caller can tell "not given" apart and lay the flags over another config (a --config file).

    Returns:
        dest -> dotted field path, for `config_values`.
    """
    flags = dict(flags or {})
    if paths is None:
        paths = [f.name for f in dataclasses.fields(cls) if not dataclasses.is_dataclass(
            typing.get_type_hints(cls)[f.name])]
    out = FlagFields()
    for path in paths:
        f, tp, field_default = _resolve(cls, path)
        o = flags.pop(path, Flag())
        tp = _unwrap_optional(tp)
        name = o.name or "--" + path.split(".")[-1].replace("_", "-")
        dest = name.lstrip("-").replace("-", "_")
        help_text = o.help if o.help is not None else str(f.metadata.get("help", ""))
        default = o.default if o.default is not _UNSET else (field_default if defaults else None)
        if default is MISSING:
            default = None
        kw: dict[str, Any] = {"dest": dest, "default": default}
        origin = typing.get_origin(tp)
        if tp is bool and o.type is None:
            kw["action"] = argparse.BooleanOptionalAction
        else:
            choices = o.choices or f.metadata.get("choices")
            element = tp
            if origin is Literal:
                choices = choices or typing.get_args(tp)
                element = type(typing.get_args(tp)[0])
            repeat = o.repeat if o.repeat is not None else (origin is tuple and o.type is None)
            if origin is tuple:
                element = _unwrap_optional(typing.get_args(tp)[0])
                if typing.get_origin(element) is Literal:
                    choices = choices or typing.get_args(element)
                    element = type(typing.get_args(element)[0])
            parse = o.type or element
            if not callable(parse) or typing.get_origin(parse) is not None:
                raise TypeError(f"{cls.__name__}.{path}: no parser for {tp!r}; pass Flag(type=...)")
            kw["type"] = parse
            if repeat:
                kw["action"] = "append"
                kw["default"] = None  # argparse appends to a given default list; the field's default applies
                out.repeated.add(dest)
            if choices:
                kw["choices"] = tuple(choices)
            if o.metavar:
                kw["metavar"] = o.metavar
        if o.required:
            kw["required"] = True
        shown = None if kw.get("action") is argparse.BooleanOptionalAction else default  # a bool's pair says it
        if isinstance(shown, tuple):
            shown = ", ".join(map(str, shown))
        if defaults and not o.required and shown not in (None, "") and "(default" not in help_text:
            help_text = f"{help_text} (default: {shown})" if help_text else f"default: {shown}"
        kw["help"] = help_text.replace("%", "%%")
        parser.add_argument(name, *o.aliases, **kw)
        out[dest] = path
    for path in flags:  # overrides of fields left out of `paths` are fine; of no field at all, a typo
        _resolve(cls, path)
    return out


def flag_fields(cls: type, paths: Iterable[str] | None = None, *, flags: Mapping[str, Flag] | None = None
                ) -> FlagFields:
    """What `add_config_flags(parser, cls, paths, flags=flags)` returns, without a parser."""
    return add_config_flags(argparse.ArgumentParser(add_help=False), cls, paths, flags=flags)


def config_values(ns: argparse.Namespace, dests: Mapping[str, str], *, keep_none: bool = False) -> dict[str, Any]:
    """The parsed flags as a nested dict of field values ({"adapter": {"rank": 8}}); flags left None are dropped
    (unless `keep_none`: then only repeatable flags that were not given are), repeated flags become tuples."""
    out: dict[str, Any] = {}
    for dest, path in dests.items():
        v = getattr(ns, dest)
        if v is None and (not keep_none or dest in getattr(dests, "repeated", ())):
            continue
        if isinstance(v, list):
            v = tuple(v)
        *parents, leaf = path.split(".")
        node = out
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = v
    return out


def merge_values(base: dict[str, Any], values: Mapping[str, Any]) -> dict[str, Any]:
    """`base` (a config's `to_dict()`) with `values` laid over it, nested dicts merged key by key."""
    out = dict(base)
    for k, v in values.items():
        out[k] = merge_values(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), dict) else v
    return out

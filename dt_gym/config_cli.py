"""Command-line flags generated from a ``@dataclass`` config, so a config's defaults have one source.

``add_config_arguments(parser, RefinerConfig)`` adds ``--num-candidates``, ``--sigma``, ... (one flag per field,
its type from the annotation, its help from the field's trailing ``# comment`` in the class source) with default
``None`` ("not given"); ``config_from_args(args, RefinerConfig, **fixed)`` builds the config from the flags that
were given, so every default stays the dataclass's own.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import re
import types
import typing

__all__ = ["add_config_arguments", "config_from_args", "given_fields", "field_help"]


def field_help(cls: type) -> dict[str, str]:
    """``{field: trailing comment}`` read from the dataclass source, the class's own comment first, then its
    bases' (empty where the source is unavailable)."""
    out = {}
    for klass in cls.__mro__:
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            source = inspect.getsource(klass)
        except (OSError, TypeError):
            continue
        for m in re.finditer(r"^\s+(\w+)\s*:[^=\n]*=[^#\n]*#\s*(.+)$", source, re.MULTILINE):
            out.setdefault(m.group(1), m.group(2).strip())
    return out


def _flag(name: str, prefix: str, rename: dict[str, str]) -> str:
    return "--" + rename.get(name, prefix + name).replace("_", "-")


def _dest(name: str, prefix: str) -> str:
    return f"{prefix}{name}"


def _argument_type(hint) -> tuple[type, dict]:
    """``(element type, extra add_argument kwargs)`` for a field annotation."""
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType) and len(args) == 1:
        return _argument_type(args[0])
    if origin in (tuple, list):
        elem = args[0] if args else str
        return elem, {"nargs": "*"}
    if hint is bool:
        return bool, {"action": argparse.BooleanOptionalAction}
    if hint in (int, float, str):
        return hint, {}
    raise TypeError(f"config_cli: no command-line form for a field of type {hint!r}")


def add_config_arguments(parser: argparse.ArgumentParser, cls: type, prefix: str = "", exclude=(),
                         rename: dict[str, str] | None = None, title: str | None = None,
                         types: dict | None = None, defaults: dict | None = None, choices: dict | None = None):
    """One flag per field of dataclass ``cls`` (except ``exclude``); ``rename`` maps a field to another flag name
    (e.g. ``{"seed": "refiner_seed"}`` where ``--seed`` is taken). Defaults print in the help, but the parsed
    value is ``None`` unless the flag is given. ``types`` gives a field a validating argument type (e.g.
    ``positive_int``), ``choices`` its allowed values, ``defaults`` the default the help shows where a command
    passes its own to :func:`config_from_args`. Returns the argument group (to add aliases to)."""
    rename, types, defaults, choices = rename or {}, types or {}, defaults or {}, choices or {}
    hints = typing.get_type_hints(cls)
    helps = field_help(cls)
    group = parser.add_argument_group(title or f"{cls.__name__} (defaults: the dataclass's)")
    for f in dataclasses.fields(cls):
        if f.name in exclude:
            continue
        elem, extra = _argument_type(hints[f.name])
        default = f.default if f.default is not dataclasses.MISSING else None
        default = defaults.get(f.name, default)
        text = f"{helps.get(f.name, f.name)} (default: {default!r})".replace("%", "%%")
        kwargs = {"dest": _dest(f.name, prefix), "default": None, "help": text, **extra}
        if "action" not in extra:
            kwargs["type"] = types.get(f.name, elem)
            kwargs["metavar"] = elem.__name__.upper()
            if f.name in choices:
                kwargs["choices"] = choices[f.name]
        group.add_argument(_flag(f.name, prefix, rename), **kwargs)
    return group


def config_from_args(args: argparse.Namespace, cls: type, prefix: str = "", **fixed):
    """``cls(**given flags, **fixed)``: fields whose flag was not given keep the dataclass default."""
    values = {}
    for f in dataclasses.fields(cls):
        v = getattr(args, _dest(f.name, prefix), None)
        if v is not None:
            values[f.name] = tuple(v) if isinstance(v, list) else v
    values.update(fixed)
    return cls(**values)


def given_fields(args: argparse.Namespace, cls: type, prefix: str = "") -> list[str]:
    """The fields of ``cls`` whose flag was given on the command line (the others keep the dataclass default)."""
    return [f.name for f in dataclasses.fields(cls) if getattr(args, _dest(f.name, prefix), None) is not None]

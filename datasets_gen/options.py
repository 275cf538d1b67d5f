"""Command-line flags built from dataclass fields, so every default is declared once (on the field).

A flag's help text, choices and style travel in the field's ``metadata`` (``cli_help``,
``cli_choices``, ``cli_action``); for fields of classes this package does not own (the env config),
:func:`add_fields` takes them as ``extra``. The default always comes from the dataclass.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import typing
from collections.abc import Iterable, Mapping
from types import NoneType, UnionType
from typing import Any


def cli(help: str, *, choices: Iterable[str] | None = None, action: str | None = None) -> dict:
    """Field metadata for a flag: ``field(default=..., metadata=cli("help"))``.

    ``action="store_true"`` makes a bool field a bare switch (``--resume``); by default a bool
    field becomes ``--x/--no-x``.
    """
    meta: dict[str, Any] = {"cli_help": help}
    if choices is not None:
        meta["cli_choices"] = tuple(choices)
    if action is not None:
        meta["cli_action"] = action
    return meta


def flag_name(field_name: str) -> str:
    return "--" + field_name.replace("_", "-")


def _scalar_type(annotation: Any) -> type:
    """``int`` for ``int``, ``str`` for ``str | None``: the type argparse converts a value with."""
    if isinstance(annotation, UnionType) or typing.get_origin(annotation) is typing.Union:
        args = [a for a in typing.get_args(annotation) if a is not NoneType]
        if len(args) != 1:
            raise TypeError(f"cannot build a flag for a field of type {annotation}")
        return args[0]
    return annotation


def add_fields(
    parser: argparse.ArgumentParser,
    cls: type,
    names: Iterable[str],
    extra: Mapping[str, dict] | None = None,
) -> None:
    """Add one flag per field of dataclass ``cls`` named in ``names``, defaulting to the field's default.

    A field without a default becomes a required flag. ``extra`` maps a field name to
    :func:`cli` metadata for classes whose fields carry none.
    """
    hints = typing.get_type_hints(cls)
    by_name = {f.name: f for f in dataclasses.fields(cls)}
    for name in names:
        f = by_name[name]
        meta = {**f.metadata, **(extra or {}).get(name, {})}
        kind = _scalar_type(hints[name])
        kwargs: dict[str, Any] = {"dest": name, "help": meta.get("cli_help", "")}
        if f.default is not dataclasses.MISSING:
            kwargs["default"] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            kwargs["default"] = f.default_factory()
        else:
            kwargs["required"] = True
        if kind is bool:
            kwargs["action"] = meta.get("cli_action", argparse.BooleanOptionalAction)
        else:
            kwargs["type"] = kind
            if "cli_choices" in meta:
                kwargs["choices"] = meta["cli_choices"]
        parser.add_argument(flag_name(name), **kwargs)


def name_flags(message: str, names: Iterable[str]) -> str:
    """``message`` with a leading field name of ``names`` (``object_height must be ...``) written as its flag.

    Config classes name their fields; a command-line user typed the flags.
    """
    for name in sorted(names, key=len, reverse=True):
        if re.match(rf"{name}\b", message):
            return flag_name(name) + message[len(name):]
    return message


def values(ns: argparse.Namespace, cls: type, names: Iterable[str]) -> dict[str, Any]:
    """The parsed values of the flags :func:`add_fields` added for ``names``, as constructor kwargs."""
    fields = {f.name for f in dataclasses.fields(cls)}
    return {name: getattr(ns, name) for name in names if name in fields}


__all__ = ["add_fields", "cli", "flag_name", "name_flags", "values"]

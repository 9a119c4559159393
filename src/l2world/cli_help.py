"""Parser helpers. Help texts filled in only when help is shown: listing registered models or
presets, or a dataclass field's default, imports the modules that define them (torch, numba),
which building the parser for any other command, or ``l2world --help``, should not pay for.
And ``given``: a flag whose default lives in a dataclass or function signature defaults to
``None`` in the parser and is passed on only when it was given, so the default is written
once."""

from __future__ import annotations

import dataclasses
import importlib
import inspect
from typing import Callable


class LazyHelp(str):
    """An argparse help string whose ``{}`` is filled by ``fill()`` at format time."""

    def __new__(cls, text: str, fill: Callable[[], str]):
        obj = super().__new__(cls, text)
        obj.fill = fill
        return obj

    def __mod__(self, params):
        return str.__mod__(self.format(self.fill()), params)


def model_names_help(text: str) -> LazyHelp:
    def names():
        from l2world.models.base import model_names
        return ", ".join(model_names())
    return LazyHelp(text, names)


def default_help(text: str, where: str) -> LazyHelp:
    """``text`` with its ``{}`` filled by the default of ``where`` ("module:Class.field", a
    dataclass field, or "module:function.parameter"), read when help is shown: the value is
    written in the dataclass or the signature only."""
    def fill():
        module, _, attr = where.partition(":")
        name, _, field = attr.partition(".")
        obj = getattr(importlib.import_module(module), name)
        value = (obj.__dataclass_fields__[field].default if dataclasses.is_dataclass(obj)
                 else inspect.signature(obj).parameters[field].default)
        return " ".join(map(str, value)) if isinstance(value, (tuple, list)) else str(value)
    return LazyHelp(text, fill)


def given(a, names: dict[str, str]) -> dict:
    """{keyword: value} of the flags in ``names`` ({flag dest: keyword}) that were given (not
    None): the keywords of the call, whose defaults then apply to the rest."""
    return {key: getattr(a, dest) for dest, key in names.items() if getattr(a, dest) is not None}

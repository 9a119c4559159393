"""Help texts filled in only when help is shown: listing registered models or presets imports
the modules that define them (torch, numba), which building the parser for any other command,
or ``l2world --help``, should not pay for."""

from __future__ import annotations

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

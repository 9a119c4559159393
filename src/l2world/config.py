"""Stage configs: frozen dataclasses built from named presets that stack, then ``key=value``
overrides. Unknown preset names and unknown keys are rejected with the list of valid ones."""

from __future__ import annotations

import dataclasses
import json
import typing
from typing import Sequence

from l2world.errors import L2WorldError


class ConfigError(L2WorldError, ValueError):
    """A preset name, key or value that the config does not accept."""


def _coerce(cls, key: str, value):
    hints = typing.get_type_hints(cls)
    typ = hints[key]
    if isinstance(value, str):
        try:
            if typ is bool:
                if value.lower() not in ("1", "0", "true", "false", "yes", "no"):
                    raise ValueError
                return value.lower() in ("1", "true", "yes")
            if typ in (int, float, str):
                return typ(value)
            return json.loads(value)
        except ValueError:
            raise ConfigError(f"{cls.__name__}.{key}: cannot read {value!r} as {typ}") from None
    if typ is float and isinstance(value, int):
        return float(value)
    return value


def build(cls, presets: dict[str, dict], names: Sequence[str] = (),
          overrides: Sequence[str] | dict = ()):
    """``cls`` from the stacked presets ``names`` (later ones win), then the overrides."""
    fields = {f.name for f in dataclasses.fields(cls)}
    values: dict = {}
    for name in names:
        if name not in presets:
            raise ConfigError(f"unknown preset {name!r}; valid: {', '.join(presets)}")
        values.update(presets[name])
    items = overrides.items() if isinstance(overrides, dict) else [_split(o) for o in overrides]
    for key, value in items:
        values[key] = value
    unknown = sorted(set(values) - fields)
    if unknown:
        raise ConfigError(f"unknown {cls.__name__} key(s) {', '.join(unknown)}; "
                          f"valid: {', '.join(sorted(fields))}")
    return cls(**{k: _coerce(cls, k, v) for k, v in values.items()})


def _split(item: str) -> tuple[str, str]:
    if "=" not in item:
        raise ConfigError(f"override {item!r} is not key=value")
    key, value = item.split("=", 1)
    return key.strip(), value.strip()


def to_dict(cfg) -> dict:
    return dataclasses.asdict(cfg)


def diff(a: dict, b: dict) -> dict:
    """Keys whose values differ: {key: (a_value, b_value)}."""
    return {k: (a.get(k), b.get(k)) for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)}

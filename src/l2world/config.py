"""Stage configs: frozen dataclasses built from named presets that stack, then ``key=value``
overrides. Unknown preset names and unknown keys are rejected with the list of valid ones."""

from __future__ import annotations

import dataclasses
import json
import typing
from typing import Callable, Sequence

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


def build_sections(classes: dict[str, type], presets: Callable[[str], dict[str, dict]],
                   names: Sequence[str] = (), overrides: Sequence[str] | dict = (),
                   what: str = "") -> dict[str, object]:
    """The one config builder: {section: config} of ``classes`` ({section: frozen dataclass})
    from the stacked presets ``names`` (``presets(name)`` gives {section: {field: value}};
    later ones win), then ``overrides`` (``key=value`` strings or a dict). A key is
    ``section.field`` or a bare field name that exactly one section has; an unknown or
    ambiguous key is a ``ConfigError`` naming it, ``what`` (the config) and the valid keys.
    Every value is coerced to its field's type and checked when its section is built."""
    owners: dict[str, list[str]] = {}
    for sec, cls in classes.items():
        for f in dataclasses.fields(cls):
            owners.setdefault(f.name, []).append(sec)
    values: dict[str, dict] = {s: {} for s in classes}

    def put(key: str, value, where: str):
        sec, _, name = key.rpartition(".")
        if not sec and key in owners and len(owners[key]) > 1:
            raise ConfigError(f"key {key!r} is ambiguous; write one of "
                              f"{', '.join(f'{s}.{key}' for s in owners[key])}")
        if not sec and key in owners:
            sec = owners[key][0]
        if sec not in classes or name not in {f.name for f in dataclasses.fields(classes[sec])}:
            prefix = (lambda s: f"{s}.") if len(classes) > 1 else (lambda s: "")
            valid = ", ".join(prefix(s) + n for s, c in classes.items()
                              for n in sorted(f.name for f in dataclasses.fields(c)))
            raise ConfigError(f"unknown key {key!r} ({where}) for {what}; valid: {valid}")
        values[sec][name] = _coerce(classes[sec], name, value)

    for name in names:
        for sec, items in presets(name).items():
            for k, v in items.items():
                put(f"{sec}.{k}" if sec else k, v, f"preset {name}")
    for k, v in overrides.items() if isinstance(overrides, dict) else map(_split, overrides):
        put(k, v, "override")
    return {s: cls(**values[s]) for s, cls in classes.items()}


def build(cls, presets: dict[str, dict], names: Sequence[str] = (),
          overrides: Sequence[str] | dict = ()):
    """``cls`` (one section) from the stacked presets ``names`` (``presets``: {name: {field:
    value}}; later ones win), then the overrides; ``build_sections`` does the work."""
    def preset(name: str) -> dict[str, dict]:
        if name not in presets:
            raise ConfigError(f"unknown preset {name!r}; valid: {', '.join(presets)}")
        return {"": presets[name]}
    return build_sections({"": cls}, preset, names, overrides, cls.__name__)[""]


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

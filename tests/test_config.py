"""config.build_sections, the one config builder: presets stack, overrides win, keys are
section.field or an unambiguous bare field, and bad keys or presets are one-line errors."""

from dataclasses import dataclass

import pytest

from l2world.config import ConfigError, build, build_sections


@dataclass(frozen=True, kw_only=True)
class A:
    x: int = 1
    lr: float = 0.1


@dataclass(frozen=True, kw_only=True)
class B:
    lr: float = 0.2
    name: str = "b"
    flag: bool = False


PRESETS = {"p": {"a": {"x": 2}, "b": {"name": "p"}}, "q": {"a": {"x": 3}}}


def _build(names=(), overrides=()):
    return build_sections({"a": A, "b": B}, PRESETS.__getitem__, names, overrides, "toy")


def test_presets_stack_and_overrides_win_with_types_coerced():
    got = _build(["p", "q"], ["b.lr=0.5", "flag=yes", "name=z"])
    assert got == {"a": A(x=3), "b": B(lr=0.5, name="z", flag=True)}
    assert _build(["q", "p"], {"a.lr": 1}) == {"a": A(x=2, lr=1.0), "b": B(name="p")}
    assert isinstance(_build(overrides={"a.lr": 1})["a"].lr, float)


def test_bad_keys_are_named_with_the_valid_ones():
    with pytest.raises(ConfigError, match="ambiguous; write one of a.lr, b.lr"):
        _build(overrides=["lr=1"])
    with pytest.raises(ConfigError, match=r"unknown key 'y' \(override\) for toy; valid: a.lr, "
                       r"a.x, b.flag, b.lr, b.name"):
        _build(overrides=["y=1"])
    with pytest.raises(ConfigError, match=r"unknown key 'c.x' \(override\)"):
        _build(overrides=["c.x=1"])
    with pytest.raises(ConfigError, match="override 'x' is not key=value"):
        _build(overrides=["x"])
    with pytest.raises(ConfigError, match="A.x: cannot read 'one'"):
        _build(overrides=["x=one"])


def test_one_section_build_keeps_its_preset_and_key_errors():
    presets = {"base": {}, "big": {"x": 9}}
    assert build(A, presets, ["big"], ["lr=0.3"]) == A(x=9, lr=0.3)
    with pytest.raises(ConfigError, match="unknown preset 'huge'; valid: base, big"):
        build(A, presets, ["huge"])
    with pytest.raises(ConfigError, match=r"unknown key 'a.x' \(override\) for A; valid: lr, x"):
        build(A, presets, overrides=["a.x=1"])

"""Presets: every model's own sizes plus the shared data, optim and runtime keys, per section.

``fixtures/resolved_configs.json`` holds the resolved run config of every model at every
preset (alone, after cartpole or maze-paper, and the model's default) as the code resolved
them before the models carried their own sizes (commit c13f15b, the flat shared presets): the
move changed none of them."""

import dataclasses
import json
from pathlib import Path

import pytest

from l2world.config import ConfigError
from l2world.models.base import get_model, model_names
from l2world.run_config import (PRESETS, SECTIONS, build_run_config, preset_names,
                                  run_config_from_dict)

RESOLVED = json.loads((Path(__file__).parent / "fixtures/resolved_configs.json").read_text())


def _with_defaults(saved: dict) -> dict:
    """A saved run config with fields added since at their defaults (as a resumed run sees it)."""
    return run_config_from_dict(saved).to_dict()


@pytest.mark.parametrize("key", sorted(RESOLVED))
def test_every_preset_resolves_as_before_the_models_owned_their_sizes(key):
    model, stack = key.split(" | ")
    presets = [get_model(model).default_preset] if stack == "default" else stack.split()
    assert build_run_config(model, presets).to_dict() == _with_defaults(RESOLVED[key])


def test_the_fixture_covers_every_model_and_preset():
    covered = {tuple(k.split(" | ")) for k in RESOLVED}
    assert {(m, p) for m in model_names() for p in PRESETS} <= covered


def test_every_model_has_sizes_for_every_shared_preset_and_a_default():
    for m in model_names():
        model = get_model(m)
        assert preset_names(m) == list(PRESETS), m
        assert model.default_preset in model.presets
    assert get_model("l2world-image").default_preset == "maze-paper"
    assert get_model("l2world-raw").default_preset == "cartpole"


def test_shared_presets_set_only_fields_of_their_sections():
    for name, preset in PRESETS.items():
        for sec, values in preset.items():
            assert set(values) <= {f.name for f in dataclasses.fields(SECTIONS[sec])}, name


def test_a_preset_the_model_has_no_sizes_for_is_a_one_line_error(monkeypatch):
    from l2world.models import base
    monkeypatch.setitem(base._REGISTRY, "dreamer-small", _model_with({"cpu": {}}, "cpu"))
    with pytest.raises(ConfigError, match=r"model dreamer-small has no sizes for preset "
                       r"'maze-cpu'; valid: cpu$"):
        build_run_config("dreamer-small", ["maze-cpu"])
    with pytest.raises(ConfigError, match="model l2world-raw has no sizes for preset 'huge'; "
                       "valid: cartpole, cpu, tiny, maze-paper"):
        build_run_config("l2world-raw", ["huge"])


def _model_with(presets: dict, default: str):
    """A registered-looking model whose Config has fields named like other models' and the
    optimizer's (lr, hidden, d_model)."""
    from l2world.models.base import WorldModel

    @dataclasses.dataclass(frozen=True)
    class Config:
        lr: float = 0.5
        hidden: int = 3
        d_model: int = 7

    return type("Clash", (WorldModel,), {"Config": Config, "presets": presets,
                                         "default_preset": default, "name": "clash"})


def test_model_fields_named_like_optim_or_other_models_keys_do_not_collide(monkeypatch):
    from l2world.models import base
    monkeypatch.setitem(base._REGISTRY, "clash",
                        _model_with({"tiny": {"lr": 0.25}, "cpu": {}}, "tiny"))
    tiny = build_run_config("clash", ["tiny"])
    assert (tiny.model.lr, tiny.model.hidden, tiny.model.d_model) == (0.25, 3, 7)
    assert tiny.optim.lr == 1e-3 and tiny.optim.batch_size == 4  # the shared tiny preset
    cpu = build_run_config("clash", ["cpu"])  # L2World's and Dreamer's cpu sizes stay theirs
    assert (cpu.model.hidden, cpu.model.d_model, cpu.optim.lr) == (3, 7, 2e-3)
    with pytest.raises(ConfigError, match="ambiguous; write one of model.lr, optim.lr"):
        build_run_config("clash", ["tiny"], ["lr=1"])
    assert build_run_config("clash", ["tiny"], ["model.lr=1", "optim.lr=0.1"]).model.lr == 1.0

"""Adding a world model is one new file: tests/models/toy_model.py registers itself when
imported and passes the contract test (test_contract.py), with no other edit; its presets are
its own. The toy is registered in a scratch copy of the registry, so no other test sees it."""

import importlib
import importlib.metadata
import sys
from pathlib import Path

import pytest

from l2world.config import ConfigError
from l2world.models import base
from l2world.run_config import build_run_config
from test_contract import check_contract, contract_cases


def _import_toy():
    sys.modules.pop("toy_model", None)
    return importlib.import_module("toy_model").ToyWorldModel


def _cases():
    """The toy's contract cases, from its class (imported once into a scratch registry)."""
    base.model_names()  # the built-in models first
    saved = dict(base._REGISTRY)
    try:
        return contract_cases(_import_toy())
    finally:
        base._REGISTRY.clear()
        base._REGISTRY.update(saved)
        sys.modules.pop("toy_model", None)


@pytest.fixture
def toy(monkeypatch):
    base.model_names()  # the built-in models first
    monkeypatch.setattr(base, "_REGISTRY", dict(base._REGISTRY))
    yield _import_toy()
    sys.modules.pop("toy_model", None)


def test_the_toy_registers_itself_when_imported(toy, capsys):
    assert base.get_model("toy") is toy and "toy" in base.model_names()
    assert "toy" not in base.baseline_names()
    from l2world.cli import parser
    with pytest.raises(SystemExit):
        parser().parse_args(["train", "--help"])
    assert "toy" in capsys.readouterr().out


@pytest.mark.slow
@pytest.mark.parametrize("name, recipe, window", _cases())
def test_a_model_added_in_one_file_passes_the_contract(name, recipe, window, toy, tmp_path):
    check_contract(name, recipe, window, tmp_path)


def test_the_toy_has_its_own_sizes_and_only_its_presets(toy):
    assert build_run_config("toy", ["cartpole", "tiny"]).model.hidden == 8  # not Dreamer's 16
    assert build_run_config("toy", ["cartpole"]).model.hidden == 128
    with pytest.raises(ConfigError, match="model toy has no sizes for preset 'maze-cpu'; "
                       "valid: cartpole, tiny, maze-tiny"):
        build_run_config("toy", ["maze-cpu"])


def test_a_model_of_another_package_registers_through_its_entry_point(monkeypatch):
    base.model_names()
    monkeypatch.setattr(base, "_REGISTRY", dict(base._REGISTRY))
    monkeypatch.setattr(base, "_loaded", False)
    sys.modules.pop("toy_model", None)
    ep = importlib.metadata.EntryPoint(name="toy", value="toy_model", group="l2world.models")
    monkeypatch.setattr(importlib.metadata, "entry_points",
                        lambda group: [ep] if group == "l2world.models" else [])
    assert "toy" in base.model_names()
    sys.modules.pop("toy_model", None)


def test_docs_model_md_shows_the_toy_file_itself():
    """docs/model.md's worked example is this file, so that it stays true."""
    doc = (Path(__file__).parents[2] / "docs/model.md").read_text()
    code = doc.split("## Add a world model", 1)[1].split("```python\n", 1)[1].split("```", 1)[0]
    assert code == (Path(__file__).parent / "toy_model.py").read_text()

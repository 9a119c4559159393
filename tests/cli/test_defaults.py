"""Each default is written once. A flag whose value has a default in a dataclass (EvalConfig,
StripsConfig, the run config's sections via --set) or in the signature of the function the
command calls (demo, demo_maze, show_maze) defaults to None in the parser and is passed on only
when given; NON_NONE lists every other non-None default of every command, with the reason it
lives in the parser."""

import argparse
import dataclasses
import inspect

import pytest

from l2world.cli import main, parser

_PARSER_ONLY = "read from the namespace by the command's code; no dataclass or signature default"
NON_NONE = {
    ("generate", "scale"): _PARSER_ONLY, ("generate", "workers"): _PARSER_ONLY,
    ("generate", "seed"): _PARSER_ONLY, ("generate", "engine"): _PARSER_ONLY,
    ("demo", "family"): "the positional family's default: which demo runs",
    ("bench", "scale"): _PARSER_ONLY, ("bench", "workers"): _PARSER_ONLY,
    ("bench", "steps"): _PARSER_ONLY, ("bench", "preset"): _PARSER_ONLY,
    ("theory bounds", "preset"): "a preset name, not a field: the stack starts from it",
    ("theory bounds", "sweep"): _PARSER_ONLY,
    ("theory mode", "preset"): "a preset name, not a field: the stack starts from it",
    ("train-vae", "preset"): "a preset name, not a field: the stack starts from it",
    ("transfer", "preset"): "a preset name, not a field: the stack starts from it",
    ("show maze", "seed"): "show_maze's seed has no default: the parser's is the only one",
}


def _actions(p, prefix=()):
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sp in a.choices.items():
                yield from _actions(sp, (*prefix, name))
        else:
            yield " ".join(prefix), a


def test_non_none_defaults_are_only_the_documented_ones():
    found = set()
    for command, a in _actions(parser()):
        if a.default is None or a.dest in ("help", "version"):
            continue
        if isinstance(a, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
            continue  # a switch: absent is off
        if a.dest == "set" and a.default == []:
            continue  # --set KEY=VALUE collects overrides; the values' defaults are the config's
        found.add((command, a.dest))
    assert found == set(NON_NONE)


def test_evaluate_passes_only_the_flags_given_and_its_defaults_are_evalconfigs(monkeypatch):
    import l2world.eval.evaluate as ev
    from l2world.commands.evaluate import FLAGS

    params = inspect.signature(ev.evaluate).parameters
    calls = []
    monkeypatch.setattr(ev, "evaluate", lambda *a, **kw: calls.append(kw) or "r.json")
    assert main(["evaluate", "--run", "r", "--dataset", "d", "--out", "o", "--seed", "3",
                 "--restart-from", "50", "--max-bytes", "1M"]) == 0
    assert calls == [{"progress": True, "seed": 3, "restart_t_min": 50, "max_bytes": 2 ** 20}]
    # evaluate's keywords take their defaults from EvalConfig
    cfg = {f.name: f.default for f in dataclasses.fields(ev.EvalConfig)}
    for key in set(FLAGS.values()) & set(cfg):
        assert params[key].default == cfg[key], key


def test_strips_builds_its_config_from_the_flags_given(monkeypatch):
    import l2world.report.strips as st

    cfgs = []
    monkeypatch.setattr(st, "strips", lambda runs, ds, out, cfg: cfgs.append(cfg) or out)
    assert main(["strips", "--run", "r", "--dataset", "d", "--out", "o"]) == 0
    assert main(["strips", "--run", "r", "--dataset", "d", "--out", "o", "--t", "1", "5",
                 "--k", "2"]) == 0
    assert cfgs == [st.StripsConfig(), st.StripsConfig(t=(1, 5), k=2)]


@pytest.mark.parametrize("family, target", [("cartpole", "l2world.demo:demo"),
                                            ("maze", "l2world.demo_maze:demo_maze")])
def test_demo_passes_only_the_flags_given(monkeypatch, family, target):
    import importlib
    module, name = target.split(":")
    calls = []
    monkeypatch.setattr(importlib.import_module(module), name,
                        lambda **kw: calls.append(kw))
    assert main(["demo", family, "--workers", "3", "--preset", "tiny,cpu", "--threads", "2",
                 "--no-progress"]) == 0
    want = {"overrides": [], "workers": 3, "progress": False}
    if family == "maze":
        want.update(threads=2, with_baselines=False)
    else:
        want.update(presets=["tiny", "cpu"], diagnostics=True)
    assert calls == [want]


def test_help_shows_the_dataclass_and_signature_defaults(capsys):
    from l2world.demo import demo
    from l2world.eval.evaluate import EvalConfig
    for argv, want in ((["evaluate", "--help"], f"(default {EvalConfig.restart_t_min})"),
                       (["strips", "--help"], "(default 1 100 1000)"),
                       (["demo", "--help"],
                        f"(default {inspect.signature(demo).parameters['workers'].default})")):
        with pytest.raises(SystemExit):
            main(argv)
        assert want in " ".join(capsys.readouterr().out.split()), argv


def test_diagnostic_options_default_to_none_and_give_the_configs_defaults():
    """Every diagnostic's options but the common --device, --threads and --seed default to
    None (those three are the contract of a diagnostic's run: one from outside this package
    reads them from the options); no options give the config's
    defaults, and an option named otherwise than its field reaches the field."""
    from l2world.eval.diagnose import horizon, memory
    from l2world.eval.diagnose.cli import diagnostic_parser
    from l2world.eval.diagnose.registry import diagnostics
    base = ["--run", "r", "--dataset", "d", "--out", "o"]
    for name, d in diagnostics().items():
        p = diagnostic_parser(d)
        set_ = {a.dest for a in p._actions if a.default is not None and a.dest != "help"
                and not isinstance(a, argparse._StoreTrueAction)}
        assert set_ == {"device", "threads", "seed"}, name
    for module, name, cls in ((horizon, "horizon", horizon.HorizonConfig),
                              (memory, "memory-map", memory.MemoryConfig)):
        assert module._config(diagnostic_parser(diagnostics()[name]).parse_args(base)) == cls()
    p = diagnostic_parser(diagnostics()["horizon"])
    got = horizon._config(p.parse_args([*base, "--restart-from", "7", "--restart-stride", "3",
                                        "--windows", "2", "5", "--seed", "4"]))
    assert got == horizon.HorizonConfig(t_min=7, stride=3, windows=(2, 5), seed=4)
    p = diagnostic_parser(diagnostics()["memory-map"])
    assert memory._config(p.parse_args([*base, "--envs", "2"])).n_envs == 2

"""``l2world diagnose WHAT ...``: argument parsing of the diagnostics in the registry
(``eval.diagnose.registry``); each diagnostic's options, run, figure and table are in its own
file. The registry is loaded (torch with it) only when a diagnostic is named or listed, so
building the parser for another command, or ``l2world --help``, does not pay for it."""

from __future__ import annotations

import argparse
import dataclasses
import shlex
from pathlib import Path

from l2world.cli_help import LazyHelp


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--run", required=True, metavar="RUN")
    p.add_argument("--dataset", required=True, nargs="+", metavar="EVALDIR",
                   help="evaluation sets (one result each)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output: diagnose-*.json and figures (a results directory, for "
                   "`l2world report` to show them)")
    p.add_argument("--device", default="cpu", help="cpu, cuda, cuda:N or auto")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    p.add_argument("--seed", type=int, default=0, help="eval seed (part of the result's key)")
    p.add_argument("--batch-size", type=int, help="trajectories per batch")


def config_of(cls, a: argparse.Namespace, renames: dict[str, str] | None = None):
    """``cls`` (a diagnostic's frozen config) from the options given: each field from the
    option of its name (``renames``: {field: option dest} where they differ) when that is not
    None, lists as tuples; the others keep the dataclass's defaults, written there alone
    (the options default to None)."""
    kw = {}
    for f in dataclasses.fields(cls):
        v = getattr(a, (renames or {}).get(f.name, f.name), None)
        if v is not None:
            kw[f.name] = tuple(v) if isinstance(v, list) else v
    return cls(**kw)


def shown(cls, field: str) -> str:
    """The default of ``cls.field`` as help text shows it: "1 10 100" for a tuple."""
    v = next(f.default for f in dataclasses.fields(cls) if f.name == field)
    return " ".join(map(str, v)) if isinstance(v, tuple) else str(v)


def diagnostic_parser(d) -> argparse.ArgumentParser:
    """The options of diagnostic ``d``: the common ones, --checkpoint and --metric where it
    takes them, then its own."""
    p = argparse.ArgumentParser(prog=f"l2world diagnose {d.name}", description=d.help)
    _common(p)
    if d.checkpoint:
        p.add_argument("--checkpoint", help="a checkpoint file other than RUN/ckpt.pt")
    if d.metric:
        p.add_argument("--metric", help="metric (default: psnr, else mse, else latent_mse)")
    d.add_arguments(p)
    p.set_defaults(checkpoint=None, metric=None)
    return p


class _Names:
    """The registered names, loaded on first use (argparse checks WHAT against them)."""

    def _names(self):
        from l2world.eval.diagnose.registry import diagnostics
        return list(diagnostics())

    def __contains__(self, name) -> bool:
        return name in self._names()

    def __iter__(self):
        return iter(self._names())


def _listing() -> str:
    from l2world.eval.diagnose.registry import diagnostics
    return "\n".join(f"  {name:<18} {d.help}" for name, d in diagnostics().items())


def add_parser(subparsers, func) -> argparse.ArgumentParser:
    """Add ``diagnose WHAT [options]``; ``func(args)`` runs it (``l2world.cli``), with the
    options of WHAT parsed by ``run_from_args``."""
    p = subparsers.add_parser(
        "diagnose", help="ICL diagnostics of a run (`l2world diagnose --help` lists them)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=LazyHelp("%(prog)s WHAT --help: the options of one.\n\ndiagnostics:\n{}",
                             _listing))
    p.add_argument("what", metavar="WHAT", choices=_Names(), help="the diagnostic")
    p.add_argument("options", nargs=argparse.REMAINDER, help="its options (WHAT --help)")
    p.set_defaults(func=func)
    return p


def command_line(what: str, p: argparse.ArgumentParser, a: argparse.Namespace) -> str:
    """The ``l2world diagnose`` command of parsed arguments (non-default options only)."""
    args = ["l2world", "diagnose", what]
    for act in p._actions:
        if not act.option_strings or act.dest == "help":
            continue
        v = getattr(a, act.dest)
        if v == act.default or v is None:
            continue
        flag = act.option_strings[-1]
        if isinstance(v, bool):
            args.append(flag)
        else:
            args += [flag, *map(str, v if isinstance(v, list) else [v])]
    return shlex.join(args)


def run_from_args(a: argparse.Namespace) -> list[Path]:
    """Parse the options of the diagnostic ``a.what`` and run it on every --dataset; the
    result files."""
    from l2world.eval.diagnose.registry import diagnostics
    d = diagnostics()[a.what]
    p = diagnostic_parser(d)
    opts = p.parse_args(a.options)
    return d.run(opts, command_line(d.name, p, opts))

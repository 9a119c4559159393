"""``l2world theory mode``: which mode (ER or EL) is a trained sequence model in? Thin: it
parses arguments and calls ``theory.mode.run_mode`` (docs/theory-mode.md)."""

from __future__ import annotations

import argparse


def _mode(a: argparse.Namespace) -> None:
    import shlex
    import sys
    from pathlib import Path

    from l2world.theory.mode import preset_config, run_mode

    cfg = preset_config(a.preset, a.set, **({} if a.seeds is None else {"seeds": a.seeds}))
    command = "l2world " + " ".join(shlex.quote(x) for x in sys.argv[1:]) if sys.argv[1:] \
        else f"l2world theory mode --out {a.out} --preset {a.preset}"
    s = run_mode(Path(a.out), cfg, [Path(r) for r in a.run or ()], command=command)
    lams = "; ".join(f"|E|={e} {sp} lambda={r['lambda']:.2f} "
                     f"d(prior)={r['distance']['prior']:.3f} ({', '.join(r['verdicts'])})"
                     for e, d in s["by_envs"].items() for sp, r in d.items())
    print(f"theory mode: {len(s['models'])} models in {s['seconds']:.1f} s; {lams}; "
          f"report: {Path(a.out) / 'report.md'}")


def add_mode_parser(theory_subparsers) -> argparse.ArgumentParser:
    """Add ``mode`` to the subparsers of ``l2world theory``."""
    from l2world.cli_help import LazyHelp

    def presets():
        from l2world.theory.mode import PRESETS
        return ", ".join(PRESETS)
    p = theory_subparsers.add_parser(
        "mode", help="train GSA world models on few/many envs and diagnose ER vs EL mode")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output: runs/, results/*.csv.gz, mode.json, mode.png, report.md")
    p.add_argument("--preset", default="cpu", help=LazyHelp("one of {}", presets))
    p.add_argument("--set", nargs="*", action="extend", default=[], metavar="KEY=VALUE",
                   help="override ModeConfig fields, e.g. steps=2000 env_counts=[4,64,1024]")
    p.add_argument("--seeds", type=int, metavar="N",
                   help="train N seeds per |E| (model init and batch order; the family and "
                        "eval data stay), report the mean and a CI over seeds (= --set seeds=N)")
    p.add_argument("--run", nargs="+", metavar="RUN",
                   help="diagnose these existing run dirs instead of training")
    p.set_defaults(func=_mode)
    return p

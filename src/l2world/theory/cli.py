"""``l2world theory ...``: Theorem 1 with ideal learners (docs/theory.md). Thin: it parses
arguments and calls ``theory.sweeps`` and ``theory.plots``."""

from __future__ import annotations

import argparse


def _bounds(a: argparse.Namespace) -> None:
    from pathlib import Path

    from l2world.config import ConfigError, build
    from l2world.theory.plots import render
    from l2world.theory.sweeps import PRESETS, SWEEPS, BoundsConfig, run_bounds

    presets = [p for item in a.preset for p in item.split(",") if p]
    overrides = list(a.set) + ([f"seed={a.seed}"] if a.seed is not None else [])
    cfg = build(BoundsConfig, PRESETS, presets, overrides)
    names = [s for item in a.sweep.split(",") for s in ([*SWEEPS] if item == "all" else [item])]
    unknown = [s for s in names if s not in SWEEPS]
    if unknown or not names:
        raise ConfigError(f"unknown sweep {', '.join(map(repr, unknown)) or repr(a.sweep)}; "
                          f"valid: {', '.join(SWEEPS)}, all")
    summary = run_bounds(cfg, Path(a.out), tuple(dict.fromkeys(names)),
                         progress=not a.no_progress)
    report = render(Path(a.out))
    total = sum(summary["violations"].values())
    print(f"theory bounds: {len(summary['families'])} families in {summary['seconds']:.1f} s, "
          f"{total} bound-violating points; report: {report}")


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``theory`` (with its ``bounds`` subcommand) to the l2world subparsers."""
    from l2world.theory.sweeps import PRESETS, SWEEPS
    p = subparsers.add_parser("theory", help="Theorem 1: ideal ER/EL learners on random MDPs")
    sub = p.add_subparsers(dest="theory_command", required=True)
    b = sub.add_parser("bounds", help="measure ER/EL errors against Theorem 1's bounds")
    b.add_argument("--out", required=True, metavar="DIR",
                   help="output: results/*.csv.gz, summary.json, figures, report.md")
    b.add_argument("--preset", nargs="+", default=["cpu"],
                   help=f"stacked presets, later win: {', '.join(PRESETS)}")
    b.add_argument("--sweep", default="all", metavar="NAME[,NAME]",
                   help=f"{', '.join(SWEEPS)} or all")
    b.add_argument("--seed", type=int, help="seed of the families and contexts")
    b.add_argument("--set", nargs="*", action="extend", default=[], metavar="KEY=VALUE",
                   help="override BoundsConfig fields")
    b.add_argument("--no-progress", action="store_true", help="no per-family lines")
    b.set_defaults(func=_bounds)

    from l2world.theory.mode_cli import add_mode_parser
    add_mode_parser(sub)
    return p

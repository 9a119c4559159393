"""The ``l2world`` command line: one subcommand per stage; logic lives in the package.

Each command's parser is built by the ``add_parser(subparsers)`` of its module in
``COMMANDS`` (``l2world.commands.*`` for the stages, the rest next to their code); none of
them imports torch or numba, so ``l2world --help`` stays fast."""

from __future__ import annotations

import argparse
import importlib
import sys

from l2world import __version__

# The modules whose add_parser(subparsers) adds one command each, in `l2world --help` order.
COMMANDS = ("l2world.commands.generate", "l2world.commands.train", "l2world.commands.evaluate",
            "l2world.commands.report", "l2world.commands.strips", "l2world.commands.demo",
            "l2world.commands.bench", "l2world.theory.cli", "l2world.train.vae_cli",
            "l2world.data.verify", "l2world.data.parts", "l2world.envs.maze.show",
            "l2world.train.transfer", "l2world.commands.diagnose")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="l2world", description=__doc__.split("\n\n")[0])
    p.add_argument("--version", action="version", version=f"l2world {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    for module in COMMANDS:
        importlib.import_module(module).add_parser(sub)
    return p


def main(argv=None) -> int:
    from l2world.errors import L2WorldError
    args = parser().parse_args(argv)
    try:
        args.func(args)
    except L2WorldError as e:
        print(f"l2world {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        print(f"l2world {args.command}: interrupted{': ' + str(e) if str(e) else ''}",
              file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The diagnostics by name. Each diagnostic is one file that ends with
``register_diagnostic(Diagnostic(...))``: its command-line options, how parsed options become a
run, its figure and its table. ``l2world diagnose`` and the report iterate this registry and
name no diagnostic themselves.

The built-in ones are the modules of this package that register one (found by listing the
package, so a new file here is all it takes); a diagnostic outside it registers when its module
is imported, or through the entry-point group ``l2world.diagnostics``. Loading imports torch, so
the parser does it only when a diagnostic is named or listed (``eval.diagnose.cli``).
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path
from typing import Callable

ENTRY_POINTS = "l2world.diagnostics"


@dataclass(frozen=True, kw_only=True)
class Diagnostic:
    name: str  # WHAT of ``l2world diagnose WHAT``, the ``diagnostic`` of its result files
    help: str  # one line, for ``l2world diagnose --help``
    title: str  # the report section's lead ("context shuffling")
    about: str  # what it measures and what the paper expects, for the report
    add_arguments: Callable[[argparse.ArgumentParser], None]  # its own options
    run: Callable[[argparse.Namespace, str], list[Path]]  # (options, command line) -> results
    plot: Callable  # combined: (results, png path); else (one result, png path)
    table: Callable[[list[dict]], list[str]]  # results -> Markdown lines
    combined: bool = True  # one figure for all results of this kind, else one per result
    checkpoint: bool = True  # takes --checkpoint
    metric: bool = True  # takes --metric
    rank: int = 100  # place in the CLI's list and the report (lowest first)


_REGISTRY: dict[str, Diagnostic] = {}
_loaded = False


def register_diagnostic(d: Diagnostic) -> Diagnostic:
    _REGISTRY[d.name] = d
    return d


def diagnostics() -> dict[str, Diagnostic]:
    """{name: diagnostic}, every registered one, by rank."""
    global _loaded
    if not _loaded:
        _loaded = True
        import l2world.eval.diagnose as package
        for info in pkgutil.iter_modules(package.__path__):
            importlib.import_module(f"{package.__name__}.{info.name}")
        for ep in entry_points(group=ENTRY_POINTS):
            ep.load()
    return dict(sorted(_REGISTRY.items(), key=lambda kv: (kv[1].rank, kv[0])))


def per_dataset(diagnose: Callable, config: Callable[[argparse.Namespace], object]) -> Callable:
    """A ``run`` of the usual shape: ``diagnose(run, dataset, out, cfg, checkpoint, ...)``
    once per ``--dataset``, with the config that ``config(options)`` builds."""
    def run(a: argparse.Namespace, command: str) -> list[Path]:
        cfg = config(a)
        return [diagnose(a.run, ds, a.out, cfg, a.checkpoint, device=a.device,
                         threads=a.threads, command=command) for ds in a.dataset]
    return run

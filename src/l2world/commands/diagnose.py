"""``l2world diagnose WHAT``: a registered diagnostic of a run, then its figures
(``eval.diagnose.cli`` parses the diagnostic's own options; ``report.diagnostics`` draws)."""

from __future__ import annotations


def run(a) -> None:
    from l2world.eval.diagnose.cli import run_from_args
    from l2world.report.diagnostics import draw_result
    for path in run_from_args(a):
        figs = [str(f) for f in draw_result(path) if f.is_file()]
        print(f"diagnostic: {path}" + (f"; figures: {', '.join(figs)}" if figs else ""))


def add_parser(sub) -> None:
    from l2world.eval.diagnose.cli import add_parser as add_diagnose_parser
    add_diagnose_parser(sub, run)

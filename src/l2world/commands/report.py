"""``l2world report``: figures and tables from results files alone (docs/report.md)."""

from __future__ import annotations


def run(a) -> None:
    from l2world.report.report import report
    md = report(a.results, a.out, a.metric)
    print(f"report: {md} and {md.with_suffix('.html')}")


def add_parser(sub) -> None:
    r = sub.add_parser("report", help="figures and tables from results files")
    r.add_argument("results", nargs="+", help="results files or directories")
    r.add_argument("--out", required=True, metavar="DIR")
    r.add_argument("--metric", help="error metric to report (default: mse if present, else "
                   "the one the results hold, e.g. tv for theory mode)")
    r.add_argument("--no-progress", action="store_true", help="no progress bars")
    r.set_defaults(func=run)

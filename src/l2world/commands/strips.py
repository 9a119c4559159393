"""``l2world strips``: ground truth against k-step predictions at chosen T (PNG, GIF)."""

from __future__ import annotations

from l2world.cli_help import default_help, given


# flag dest -> StripsConfig field; unset flags take the dataclass's defaults
FLAGS = {"t": "t", "k": "k", "n": "n", "pick": "pick", "search": "search"}
_CFG = "l2world.report.strips:StripsConfig."


def run(a) -> None:
    from l2world.report.strips import StripsConfig, strips
    kw = given(a, FLAGS)
    cfg = StripsConfig(**{**kw, **({"t": tuple(kw["t"])} if "t" in kw else {})})
    print(f"strips: {strips(a.run, a.dataset, a.out, cfg)}")


def add_parser(sub) -> None:
    s = sub.add_parser("strips", help="ground truth vs k-step predictions at chosen T (PNG, GIF)")
    s.add_argument("--run", required=True, nargs="+", metavar="RUN", help="image-model runs")
    s.add_argument("--dataset", required=True, metavar="EVALDIR", help="a frame set")
    s.add_argument("--out", required=True, metavar="DIR",
                   help="output directory (a results directory, for the report to embed them)")
    s.add_argument("--t", nargs="+", type=int, metavar="T",
                   help=default_help("context lengths T (default {})", _CFG + "t"))
    s.add_argument("--k", type=int, help=default_help("horizons 1..k (default {})", _CFG + "k"))
    s.add_argument("--n", type=int,
                   help=default_help("trajectories shown (default {})", _CFG + "n"))
    s.add_argument("--pick", choices=["worst", "first"], help=default_help(
        "worst: lowest mean PSNR among the searched trajectories (default {})", _CFG + "pick"))
    s.add_argument("--search", type=int, help=default_help(
        "trajectories searched (worst; default {})", _CFG + "search"))
    s.set_defaults(func=run)

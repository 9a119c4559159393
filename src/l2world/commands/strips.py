"""``l2world strips``: ground truth against k-step predictions at chosen T (PNG, GIF)."""

from __future__ import annotations


def run(a) -> None:
    from l2world.report.strips import StripsConfig, strips
    cfg = StripsConfig(t=tuple(a.t), k=a.k, n=a.n, pick=a.pick, search=a.search)
    print(f"strips: {strips(a.run, a.dataset, a.out, cfg)}")


def add_parser(sub) -> None:
    s = sub.add_parser("strips", help="ground truth vs k-step predictions at chosen T (PNG, GIF)")
    s.add_argument("--run", required=True, nargs="+", metavar="RUN", help="image-model runs")
    s.add_argument("--dataset", required=True, metavar="EVALDIR", help="a frame set")
    s.add_argument("--out", required=True, metavar="DIR",
                   help="output directory (a results directory, for the report to embed them)")
    s.add_argument("--t", nargs="+", type=int, default=[1, 100, 1000], metavar="T",
                   help="context lengths T")
    s.add_argument("--k", type=int, default=8, help="horizons 1..k")
    s.add_argument("--n", type=int, default=2, help="trajectories shown")
    s.add_argument("--pick", choices=["worst", "first"], default="worst",
                   help="worst: lowest mean PSNR among the searched trajectories")
    s.add_argument("--search", type=int, default=64, help="trajectories searched (worst)")
    s.set_defaults(func=run)

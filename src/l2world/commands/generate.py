"""``l2world generate KIND``: a dataset of one environment family (docs/datasets.md)."""

from __future__ import annotations

# flags that belong to some families only: {flag: families that take it}
FAMILY_FLAGS = {"view": ("maze",), "window": ("maze",), "part": ("maze",),
                "frame_store": ("maze",), "behaviour": ("maze",),
                "texture_filter": ("maze",), "maze_size": ("maze",),
                "eval_homogeneous_of": ("maze",), "eval_seen_of": ("maze", "miniworld"),
                "eval_unseen_of": ("maze", "miniworld"), "envs": ("maze", "miniworld"),
                "traj_len": ("maze", "miniworld"), "frames": ("maze", "miniworld"),
                "resolution": ("maze", "miniworld")}


def refuse_foreign_flags(a) -> None:
    """A flag given for a family that does not use it is an error, not silently ignored."""
    from l2world.data.format import DatasetError
    for key, families in FAMILY_FLAGS.items():
        if getattr(a, key, None) is not None and a.kind not in families:
            raise DatasetError(f"generate {a.kind}: --{key.replace('_', '-')} does not apply "
                               f"(only to {' and '.join(families)})")
    if a.kind == "maze" and a.window is not None and not (a.view or "").startswith("topdown"):
        raise DatasetError("generate maze: --window applies to the top-down views only "
                           "(--view topdown or topdown-raw)")
    if a.kind == "maze" and a.frame_store not in (None, "raw") and (a.view or "").startswith(
            "topdown"):
        raise DatasetError("generate maze: --frame-store applies to first-person frames only")


def run(a) -> None:
    from l2world import locks
    refuse_foreign_flags(a)
    a.view = a.view or "first-person"
    a.texture_filter = a.texture_filter or "mip"
    with locks.new_dir_removed_on_error(a.out):  # a second generate into DIR is refused
        locks.acquire(a.out, "dataset")
        from l2world.data.engines import generate_with_engine
        generate_with_engine(a, run_family)


def run_family(a) -> None:
    if a.kind == "miniworld":
        from l2world.data.miniworld import generate_miniworld_from_args
        print(f"dataset ready: {generate_miniworld_from_args(a)}")
        return
    if a.kind == "maze" and a.view.startswith("topdown"):
        from l2world.data.maze_topdown import generate_topdown_from_args
        print(f"dataset ready: {generate_topdown_from_args(a)}")
        return
    if a.kind == "maze":
        from l2world.data.maze import generate_maze_from_args
        print(f"dataset ready: {generate_maze_from_args(a)}")
        return
    if not a.dataset:
        from l2world.data.format import DatasetError
        raise DatasetError("generate cartpole: --dataset NAME is required")
    from l2world.data.generate import generate_cartpole
    path = generate_cartpole(a.dataset, a.out, a.scale, a.seed, a.workers,
                             progress=not a.no_progress)
    print(f"dataset ready: {path}")


def add_parser(sub) -> None:
    from l2world.data.cartpole import SETS
    from l2world.data.maze_sets import SETS as MAZE_SETS
    g = sub.add_parser("generate", help="generate a dataset")
    g.add_argument("kind", choices=["cartpole", "maze", "miniworld"], help="environment family")
    g.add_argument("--dataset", metavar="NAME",
                   help=f"cartpole: {', '.join(SETS)}; maze: {', '.join(MAZE_SETS)}")
    g.add_argument("--out", required=True, metavar="DIR", help="output directory")
    g.add_argument("--scale", type=float, default=1.0,
                   help="fraction of the paper's trajectory count (never below 1 per env)")
    g.add_argument("--workers", type=int, default=1, help="parallel worker processes")
    g.add_argument("--seed", type=int, default=0, help="global seed (environments, data)")
    g.add_argument("--resolution", type=int, default=None,
                   help="maze: image side in pixels (default: the set's)")
    g.add_argument("--envs", type=int, help="maze, custom set: number of environments")
    g.add_argument("--traj-len", type=int, help="maze, custom set: steps per trajectory")
    g.add_argument("--frames", type=int, help="maze, custom set: total frames")
    g.add_argument("--maze-size", type=int, help="maze, custom set: grid side N (odd, default 15)")
    g.add_argument("--eval-seen-of", metavar="NAME", help="maze: the seen-env eval set of NAME")
    g.add_argument("--eval-unseen-of", metavar="NAME", help="maze: the unseen eval set of NAME")
    g.add_argument("--eval-homogeneous-of", metavar="NAME",
                   help="maze, custom sets: 4 new mazes alike in all but topology, 3 "
                   "trajectories each (the memory map's set)")
    g.add_argument("--texture-filter", choices=["mip", "nearest"], default=None,
                   help="maze: texture lookup, mip (filtered, default) or nearest (unfiltered)")
    g.add_argument("--part", metavar="I/N", help="maze: write only part I of N (1-based), "
                   "joined by `l2world join`")
    g.add_argument("--frame-store", metavar="STORE", help="maze, first-person: raw (.npy, "
                   "default) or zstd[-LEVEL] (chunks along time, ~4x smaller at 128 px; "
                   "docs/maze-datasets.md#frame-store---frame-store-zstd)")
    g.add_argument("--engine", choices=["local", "ray"], default="local",
                   help="maze: local (this machine, --workers processes) or ray (one Ray task "
                   "of --workers CPUs per part, then join; needs the cluster extra)")
    g.add_argument("--parts", type=int, metavar="N", help="--engine ray: parts (default: "
                   "those already in --out, else min(shards, cluster CPUs // --workers))")
    g.add_argument("--address", metavar="ADDR", help="--engine ray: the cluster's address "
                   "(default: a local cluster started for the run)")
    g.add_argument("--view", choices=["first-person", "topdown", "topdown-raw"],
                   default=None,
                   help="maze: the paper's 3D frames, or the egocentric top-down window with "
                   "3 discrete actions as frames or as a raw vector of cell colours (the CPU "
                   "rungs, docs/results.md)")
    g.add_argument("--window", type=int, default=None, metavar="CELLS",
                   help="maze, top-down views: cells per side of the window (default 8); a "
                   "smaller window in a larger maze leaves more of the map to memory")
    g.add_argument("--behaviour", default=None, metavar="NAME",
                   help="maze, top-down views: tour (the paper's oracle touring the objects, "
                   "default) or goto (Memory Maze's walks to random points: loops and returns)")
    g.add_argument("--no-progress", action="store_true", help="no progress bars")
    g.set_defaults(func=run)

"""The ``l2world`` command line: one subcommand per stage; logic lives in the package."""

from __future__ import annotations

import argparse
import json
import sys

from l2world import __version__
from l2world.cli_help import model_names_help


# generate flags that belong to some families only: {flag: families that take it}
_FAMILY_FLAGS = {"view": ("maze",), "window": ("maze",), "part": ("maze",),
                 "frame_store": ("maze",),
                 "behaviour": ("maze",),
                 "texture_filter": ("maze",), "maze_size": ("maze",),
                 "eval_homogeneous_of": ("maze",), "eval_seen_of": ("maze", "miniworld"),
                 "eval_unseen_of": ("maze", "miniworld"), "envs": ("maze", "miniworld"),
                 "traj_len": ("maze", "miniworld"), "frames": ("maze", "miniworld"),
                 "resolution": ("maze", "miniworld")}


def _refuse_foreign_flags(a) -> None:
    """A flag given for a family that does not use it is an error, not silently ignored."""
    from l2world.data.format import DatasetError
    for key, families in _FAMILY_FLAGS.items():
        if getattr(a, key, None) is not None and a.kind not in families:
            raise DatasetError(f"generate {a.kind}: --{key.replace('_', '-')} does not apply "
                               f"(only to {' and '.join(families)})")
    if a.kind == "maze" and a.window is not None and not (a.view or "").startswith("topdown"):
        raise DatasetError("generate maze: --window applies to the top-down views only "
                           "(--view topdown or topdown-raw)")
    if a.kind == "maze" and a.frame_store not in (None, "raw") and (a.view or "").startswith(
            "topdown"):
        raise DatasetError("generate maze: --frame-store applies to first-person frames only")


def _generate(a):
    from l2world import locks
    _refuse_foreign_flags(a)
    a.view = a.view or "first-person"
    a.texture_filter = a.texture_filter or "mip"
    with locks.new_dir_removed_on_error(a.out):  # a second generate into DIR is refused
        locks.acquire(a.out, "dataset")
        from l2world.data.engines import generate_with_engine
        generate_with_engine(a, _generate_family)


def _generate_family(a):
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


def _presets(items) -> list[str]:
    return [p for item in items for p in item.split(",") if p]


def _train_config(a):
    from l2world.data.format import ShardedDataset
    from l2world.data.spec import spec_of
    from l2world.models.base import default_model_for
    from l2world.train.config import build_run_config
    model = a.model or default_model_for(spec_of(ShardedDataset(a.dataset).manifest,
                                                 f"{a.dataset}/manifest.json"))
    overrides = list(a.set)
    for flag, key in ((a.max_steps, "max_steps"), (a.epochs, "epochs"), (a.threads, "threads")):
        if flag is not None:
            overrides.append(f"{key}={flag}")
    if a.compile:
        overrides.append("compile=true")
    from l2world.models.base import get_model
    return build_run_config(model, _presets(a.preset or [get_model(model).default_preset]),
                            overrides)


def _train(a):
    from l2world.train.trainer import train
    path = train(_train_config(a), a.dataset, a.out, progress=not a.no_progress)
    print(f"run ready: {path}")


def _size(text: str) -> int:
    """argparse type of --max-bytes: '8G', '512M', '4096'."""
    from l2world.eval.memory import parse_bytes
    try:
        return parse_bytes(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _evaluate(a):
    from l2world.eval.evaluate import evaluate
    for ds in a.dataset:
        path = evaluate(a.run, ds, a.out, batch_size=a.batch_size, checkpoint=a.checkpoint,
                        device=a.device, progress=not a.no_progress, restarts=a.restart,
                        threads=a.threads, contexts=a.contexts, horizons=a.horizons,
                        seed=a.seed, restart_t_min=a.restart_from,
                        restart_stride=a.restart_stride, max_bytes=a.max_bytes)
        print(f"results: {path}")


def _report(a):
    from l2world.report.report import report
    md = report(a.results, a.out, a.metric)
    print(f"report: {md} and {md.with_suffix('.html')}")


def _diagnose(a):
    from l2world.eval.diagnose.cli import run_from_args
    from l2world.report.diagnostics import draw_result
    for path in run_from_args(a):
        figs = [str(f) for f in draw_result(path) if f.is_file()]
        print(f"diagnostic: {path}" + (f"; figures: {', '.join(figs)}" if figs else ""))


def _strips(a):
    from l2world.report.strips import StripsConfig, strips
    cfg = StripsConfig(t=tuple(a.t), k=a.k, n=a.n, pick=a.pick, search=a.search)
    print(f"strips: {strips(a.run, a.dataset, a.out, cfg)}")


def _demo(a):
    if a.family == "maze" and a.dry_run:
        from l2world.plan_resources import dry_run
        dry_run(a.out or "demo-maze", a.plan, 1.0 if a.scale is None else a.scale, a.set,
                a.seed, a.workers, a.threads, a.with_baselines, json_path=a.json)
        return
    if a.family == "maze":
        from l2world.demo_maze import demo_maze
        demo_maze(a.out or "demo-maze", a.plan, 1.0 if a.scale is None else a.scale, a.set,
                  a.seed, a.workers, a.threads, a.with_baselines, progress=not a.no_progress)
        return
    from l2world.demo import demo
    demo(a.out or "demo-out", 1 / 16 if a.scale is None else a.scale, a.eval_scale,
         [p for i in (a.preset or ["cartpole", "cpu"]) for p in i.split(",")], a.set,
         a.seed, a.workers, progress=not a.no_progress, diagnostics=not a.no_diagnostics)


def _bench(a):
    from l2world.bench.run import run_bench
    result = run_bench(a.what, a)
    text = json.dumps(result, indent=1)
    print(text)
    if a.out:
        with open(a.out, "w") as f:
            f.write(text + "\n")


def parser() -> argparse.ArgumentParser:
    from l2world.data.cartpole import SETS
    from l2world.data.maze_sets import SETS as MAZE_SETS
    from l2world.train.config import PRESETS
    p = argparse.ArgumentParser(prog="l2world", description=__doc__)
    p.add_argument("--version", action="version", version=f"l2world {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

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
    g.set_defaults(func=_generate)

    t = sub.add_parser("train", help="train a world model on a dataset")
    t.add_argument("--dataset", required=True, metavar="DIR")
    t.add_argument("--out", required=True, metavar="RUN", help="run directory (resumes if it exists)")
    t.add_argument("--model", help=model_names_help("registered world model: {} (default: "
                   "chosen from the dataset's observation kind: raw -> l2world-raw, latent -> "
                   "l2world-image)"))
    t.add_argument("--preset", nargs="+", default=None,
                   help=f"stacked presets, later win: {', '.join(PRESETS)}, each with the "
                   "model's own sizes (default: the model's default_preset, its paper scale: "
                   "cartpole or maze-paper)")
    t.add_argument("--set", nargs="*", action="extend", default=[], metavar="KEY=VALUE",
                   help="override config fields: section.key or a bare key (sections data, "
                   "model, optim, runtime; see train/config.py)")
    t.add_argument("--max-steps", type=int, help="optimizer steps budget")
    t.add_argument("--epochs", type=float, help="epochs budget (if max_steps is 0)")
    t.add_argument("--threads", type=int, help="torch threads")
    t.add_argument("--compile", action="store_true", help="torch.compile the model")
    t.set_defaults(func=_train)

    e = sub.add_parser("evaluate", help="one-step and k-step errors vs context length T")
    e.add_argument("--run", required=True, metavar="RUN")
    e.add_argument("--dataset", required=True, nargs="+", metavar="EVALDIR")
    e.add_argument("--out", required=True, metavar="RESULTS", help="results directory")
    e.add_argument("--checkpoint", help="a checkpoint file other than RUN/ckpt.pt")
    e.add_argument("--batch-size", type=int, default=512,
                   help="trajectories per batch (at most; --max-bytes may ask for fewer)")
    e.add_argument("--max-bytes", type=_size, default=0, metavar="SIZE",
                   help="memory budget of a batch, e.g. 8G, 512M (default: half the available "
                   "RAM); trajectories are streamed in time chunks to fit it")
    e.add_argument("--device", default="cpu", help="cpu, cuda, cuda:N or auto")
    e.add_argument("--threads", type=int, default=0,
                   help="torch threads (0: torch's default; 1 is faster on a busy machine)")
    e.add_argument("--restart", nargs="*", type=int, default=[], metavar="W",
                   help="horizon control: also predict with the state restarted W steps "
                   "before each position t >= --restart-from (every --restart-stride-th), "
                   "metric <m>@w<W>")
    e.add_argument("--restart-from", type=int, default=101, metavar="T",
                   help="first position t of the restart control (default 101)")
    e.add_argument("--restart-stride", type=int, default=10, metavar="N",
                   help="evaluate the restart control at every N-th position (default 10)")
    e.add_argument("--contexts", nargs="+", type=int, default=[1, 10, 100, 1000, 10000],
                   metavar="T", help="context lengths T at which the state is forked and rolled "
                   "out k steps (those shorter than the trajectories)")
    e.add_argument("--horizons", nargs="+", type=int, default=[1, 2, 4, 8], metavar="K",
                   help="rollout horizons k (k = 1: the one-step prediction, at every T; "
                   "k > 1 feeds the model's predictions back with the true actions)")
    e.add_argument("--seed", type=int, default=0,
                   help="eval seed (part of the results file's key)")
    e.set_defaults(func=_evaluate)

    r = sub.add_parser("report", help="figures and tables from results files")
    r.add_argument("results", nargs="+", help="results files or directories")
    r.add_argument("--out", required=True, metavar="DIR")
    r.add_argument("--metric", help="error metric to report (default: mse if present, else "
                   "the one the results hold, e.g. tv for theory mode)")
    r.set_defaults(func=_report)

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
    s.set_defaults(func=_strips)

    d = sub.add_parser("demo", help="the ICL demos end to end on the CPU: cart-pole (default) "
                       "or maze")
    d.add_argument("family", nargs="?", default="cartpole", choices=["cartpole", "maze"])
    d.add_argument("--out", default=None, metavar="DIR",
                   help="output directory (default: demo-out, or demo-maze for the maze demo)")
    d.add_argument("--scale", type=float, default=None,
                   help="training-set scale (cart-pole: 1/16 of the paper's sets; maze: 1 = "
                   "the plan's frames and steps)")
    d.add_argument("--eval-scale", type=float, default=0.5, help="cart-pole: evaluation-set scale")
    d.add_argument("--preset", nargs="+", default=None,
                   help="cart-pole: model presets (default: cartpole cpu)")
    d.add_argument("--plan", default="cpu", choices=["cpu", "paper", "tiny", "tiny-frames"],
                   help="maze: cpu (the top-down rung as raw cells, this machine), paper "
                   "(first-person, GPU), tiny / tiny-frames (smoke runs)")
    d.add_argument("--threads", type=int, default=1, help="maze: torch threads per stage")
    d.add_argument("--dry-run", action="store_true",
                   help="maze: print the resource plan (frames, disk, RAM, GPU memory, time per "
                   "stage, each figure's source) and check the disk; runs nothing")
    d.add_argument("--json", metavar="PATH", help="maze, --dry-run: also write the plan as JSON")
    d.add_argument("--no-diagnostics", action="store_true",
                   help="cart-pole: skip the diagnostics stage (checkpoints, shuffle, horizon, "
                   "predictive coding, memory map of the 4-envs and 8k models)")
    d.add_argument("--with-baselines", action="store_true",
                   help="maze: also train and evaluate the dreamer and nwm baselines")
    d.add_argument("--set", nargs="*", action="extend", default=[], metavar="KEY=VALUE")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--workers", type=int, default=2,
                   help="processes: data generation, and maze: models trained side by side")
    d.set_defaults(func=_demo)

    b = sub.add_parser("bench", help="benchmarks; print and write JSON")
    b.add_argument("what", choices=["generate", "gsa", "train", "maze", "maze-generate", "model",
                                       "vae", "stage2", "frame-store"])
    b.add_argument("--out", help="write the JSON here")
    b.add_argument("--scale", type=float, default=1.0, help="generate: dataset scale")
    b.add_argument("--workers", type=int, default=2, help="generate: workers")
    b.add_argument("--steps", type=int, default=20, help="train: timed steps")
    b.add_argument("--preset", nargs="+", default=["cartpole"], help="train: presets")
    b.add_argument("--no-compile", action="store_true", help="train: eager only")
    from l2world.bench.args import add_bench_args
    add_bench_args(b)
    b.set_defaults(func=_bench)

    from l2world.theory.cli import add_parser as add_theory_parser
    add_theory_parser(sub)
    from l2world.train.vae_cli import add_parser as add_vae_parsers
    add_vae_parsers(sub)
    from l2world.data.verify import add_parser as add_verify_parser
    add_verify_parser(sub)
    from l2world.data.parts import add_parser as add_join_parser
    add_join_parser(sub)
    from l2world.envs.maze.show import add_show_parser
    add_show_parser(sub)
    from l2world.train.transfer import add_parser as add_transfer_parser
    add_transfer_parser(sub)
    from l2world.eval.diagnose.cli import add_parser as add_diagnose_parser
    add_diagnose_parser(sub, _diagnose)

    for sp in (g, t, e, r, d):
        sp.add_argument("--no-progress", action="store_true", help="no progress bars")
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

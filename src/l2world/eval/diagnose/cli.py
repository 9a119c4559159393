"""``l2world diagnose WHAT ...``: argument parsing of the diagnostics; the logic is in the
modules of ``eval.diagnose`` (the figures in ``report.diagnostics``, called by ``l2world.cli``)."""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

HELP = {"shuffle": "context observations shuffled (actions in place): the loss vs T",
        "checkpoints": "several checkpoints of one run side by side, seen and unseen",
        "memory-map": "t-SNE and silhouette of the recurrent memory per layer",
        "predictive-coding": "o_T replaced by the model's own prediction: the loss afterwards",
        "horizon": "the model restarted w steps back: the metric lost against full context",
        "bme": "cart-pole: best-matching error against the model's error per env"}


def _common(p: argparse.ArgumentParser, many_datasets: bool = True) -> None:
    p.add_argument("--run", required=True, metavar="RUN")
    p.add_argument("--dataset", required=True, nargs="+" if many_datasets else None,
                   metavar="EVALDIR", help="evaluation sets (one result each)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output: diagnose-*.json and figures (a results directory, for "
                   "`l2world report` to show them)")
    p.add_argument("--device", default="cpu", help="cpu, cuda, cuda:N or auto")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    p.add_argument("--seed", type=int, default=0, help="eval seed (part of the result's key)")
    p.add_argument("--batch-size", type=int, help="trajectories per batch")


def _checkpoint(p):
    p.add_argument("--checkpoint", help="a checkpoint file other than RUN/ckpt.pt")


def _metric(p):
    p.add_argument("--metric", help="metric (default: psnr, else mse, else latent_mse)")


def add_parser(subparsers, func) -> argparse.ArgumentParser:
    """Add ``diagnose`` and its WHAT subcommands; ``func(args)`` runs one (``l2world.cli``)."""
    p = subparsers.add_parser("diagnose", help="ICL diagnostics: " + ", ".join(HELP))
    sub = p.add_subparsers(dest="what", required=True)
    sp = {w: sub.add_parser(w, help=h, description=h) for w, h in HELP.items()}
    for w, s in sp.items():
        _common(s)
        if w != "checkpoints":
            _checkpoint(s)
        if w != "bme":
            _metric(s)
        s.set_defaults(func=func, _parser=s)
    s = sp["shuffle"]
    s.add_argument("--fractions", nargs="+", type=float, default=[0.2, 0.5], metavar="F",
                   help="fraction of the context's observations moved (default 0.2 0.5)")
    s.add_argument("--contexts", nargs="+", type=int, default=[10, 100, 1000], metavar="T")
    s.add_argument("--max-trajectories", type=int, default=0, help="0: all")
    s.add_argument("--positions", type=int, default=8, metavar="P",
                   help="scored windows per trajectory and T (default 8; 1: the prefix only)")
    s = sp["checkpoints"]
    s.add_argument("--steps", nargs="+", type=int, default=[], metavar="STEP",
                   help="checkpoint steps (default: every snapshot of keep_every + the final)")
    s.add_argument("--contexts", nargs="+", type=int, default=[1, 10, 100, 1000, 10000],
                   metavar="T")
    s.add_argument("--horizons", nargs="+", type=int, default=[1], metavar="K")
    s = sp["memory-map"]
    s.add_argument("--layers", nargs="+", type=int, default=[], metavar="L",
                   help="1-based layers (default 1, L/3, 2L/3, L)")
    s.add_argument("--envs", type=int, default=4, help="environments (default 4)")
    s.add_argument("--per-env", type=int, default=3, help="trajectories per env (default 3)")
    s.add_argument("--include-seen", action="store_true", help="also training-set envs")
    s.add_argument("--max-points", type=int, default=200, help="memory states per trajectory")
    s = sp["predictive-coding"]
    s.add_argument("--contexts", nargs="+", type=int, default=[10, 100, 1000], metavar="T")
    s.add_argument("--k-max", type=int, default=8, help="offsets k = 1..K after o_T")
    s.add_argument("--sequences", type=int, default=256, help="trajectories (default 256)")
    s = sp["horizon"]
    s.add_argument("--windows", nargs="+", type=int, default=[1, 10, 100, 1000], metavar="W")
    s.add_argument("--restart-from", type=int, default=0, metavar="T",
                   help="first scored position (default: the largest w that fits)")
    s.add_argument("--restart-stride", type=int, default=10, metavar="N")
    s = sp["bme"]
    s.add_argument("--t-min", type=int, default=101, help="the model's error at t >= this")
    s.add_argument("--transitions", type=int, default=256, help="transitions per env")
    return p


def command_line(a: argparse.Namespace) -> str:
    """The ``l2world diagnose`` command of parsed arguments (non-default options only)."""
    args = ["l2world", "diagnose", a.what]
    for act in a._parser._actions:
        if not act.option_strings or act.dest == "help":
            continue
        v = getattr(a, act.dest)
        if v == act.default or v is None:
            continue
        flag = act.option_strings[-1]
        if isinstance(v, bool):
            args.append(flag)
        else:
            args += [flag, *map(str, v if isinstance(v, list) else [v])]
    return shlex.join(args)


def _batch(a, default: int) -> int:
    return a.batch_size or default


def run_from_args(a: argparse.Namespace) -> list[Path]:
    """Run the diagnostic ``a.what`` on every --dataset; the result files."""
    from l2world.eval.diagnose import bme, checkpoints, horizon, memory, predictive, shuffle
    cmd, kw = command_line(a), dict(device=a.device, threads=a.threads)
    if a.what == "checkpoints":
        cfg = checkpoints.CheckpointsConfig(tuple(a.steps), tuple(a.contexts),
                                            tuple(a.horizons), a.metric, _batch(a, 512), a.seed)
        return checkpoints.diagnose_checkpoints(a.run, a.dataset, a.out, cfg, command=cmd, **kw)
    if a.what == "shuffle":
        cfg = shuffle.ShuffleConfig(tuple(a.fractions), tuple(a.contexts), a.metric,
                                    _batch(a, 64), a.max_trajectories, a.seed, a.positions)
        fn = shuffle.diagnose_shuffle
    elif a.what == "memory-map":
        cfg = memory.MemoryConfig(tuple(a.layers), a.envs, a.per_env, a.include_seen,
                                  a.max_points, seed=a.seed)
        fn = memory.diagnose_memory
    elif a.what == "predictive-coding":
        cfg = predictive.PredictiveConfig(tuple(a.contexts), a.k_max, a.sequences, a.metric,
                                          _batch(a, 64), a.seed)
        fn = predictive.diagnose_predictive
    elif a.what == "horizon":
        cfg = horizon.HorizonConfig(tuple(a.windows), a.restart_from, a.restart_stride,
                                    a.metric, _batch(a, 512), a.seed)
        fn = horizon.diagnose_horizon
    else:
        cfg = bme.BMEConfig(a.t_min, a.transitions, _batch(a, 512), a.seed)
        fn = bme.diagnose_bme
    return [fn(a.run, ds, a.out, cfg, a.checkpoint, command=cmd, **kw) for ds in a.dataset]

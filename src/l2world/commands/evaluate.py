"""``l2world evaluate``: one-step and k-step errors against context length T (docs/eval.md)."""

from __future__ import annotations

import argparse

from l2world.cli_help import default_help, given


def size(text: str) -> int:
    """argparse type of --max-bytes: '8G', '512M', '4096'."""
    from l2world.eval.memory import parse_bytes
    try:
        return parse_bytes(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


# flag dest -> keyword of eval.evaluate.evaluate; unset flags take its defaults (EvalConfig's)
FLAGS = {"batch_size": "batch_size", "checkpoint": "checkpoint", "device": "device",
         "restart": "restarts", "threads": "threads", "contexts": "contexts",
         "horizons": "horizons", "seed": "seed", "restart_from": "restart_t_min",
         "restart_stride": "restart_stride", "max_bytes": "max_bytes"}
_CFG = "l2world.eval.evaluate:EvalConfig."


def run(a) -> None:
    from l2world.eval.evaluate import evaluate
    for ds in a.dataset:
        path = evaluate(a.run, ds, a.out, progress=not a.no_progress, **given(a, FLAGS))
        print(f"results: {path}")


def add_parser(sub) -> None:
    e = sub.add_parser("evaluate", help="one-step and k-step errors vs context length T")
    e.add_argument("--run", required=True, metavar="RUN")
    e.add_argument("--dataset", required=True, nargs="+", metavar="EVALDIR")
    e.add_argument("--out", required=True, metavar="RESULTS", help="results directory")
    e.add_argument("--checkpoint", help="a checkpoint file other than RUN/ckpt.pt")
    e.add_argument("--batch-size", type=int, help=default_help(
        "trajectories per batch (at most; --max-bytes may ask for fewer; default {})",
        _CFG + "batch_size"))
    e.add_argument("--max-bytes", type=size, metavar="SIZE",
                   help="memory budget of a batch, e.g. 8G, 512M (default: half the available "
                   "RAM); trajectories are streamed in time chunks to fit it")
    e.add_argument("--device", help="cpu (default), cuda, cuda:N or auto")
    e.add_argument("--threads", type=int,
                   help="torch threads (default 0: torch's default; 1 is faster on a busy "
                   "machine)")
    e.add_argument("--restart", nargs="*", type=int, metavar="W",
                   help="horizon control: also predict with the state restarted W steps "
                   "before each position t >= --restart-from (every --restart-stride-th), "
                   "metric <m>@w<W>")
    e.add_argument("--restart-from", type=int, metavar="T", help=default_help(
        "first position t of the restart control (default {})", _CFG + "restart_t_min"))
    e.add_argument("--restart-stride", type=int, metavar="N", help=default_help(
        "evaluate the restart control at every N-th position (default {})",
        _CFG + "restart_stride"))
    e.add_argument("--contexts", nargs="+", type=int, metavar="T", help=default_help(
        "context lengths T at which the state is forked and rolled out k steps (those "
        "shorter than the trajectories; default {})", _CFG + "contexts"))
    e.add_argument("--horizons", nargs="+", type=int, metavar="K", help=default_help(
        "rollout horizons k (k = 1: the one-step prediction, at every T; k > 1 feeds the "
        "model's predictions back with the true actions; default {})", _CFG + "horizons"))
    e.add_argument("--seed", type=int, help=default_help(
        "eval seed (part of the results file's key; default {})", _CFG + "seed"))
    e.add_argument("--no-progress", action="store_true", help="no progress bars")
    e.set_defaults(func=run)

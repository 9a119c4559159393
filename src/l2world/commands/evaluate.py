"""``l2world evaluate``: one-step and k-step errors against context length T (docs/eval.md)."""

from __future__ import annotations

import argparse


def size(text: str) -> int:
    """argparse type of --max-bytes: '8G', '512M', '4096'."""
    from l2world.eval.memory import parse_bytes
    try:
        return parse_bytes(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def run(a) -> None:
    from l2world.eval.evaluate import evaluate
    for ds in a.dataset:
        path = evaluate(a.run, ds, a.out, batch_size=a.batch_size, checkpoint=a.checkpoint,
                        device=a.device, progress=not a.no_progress, restarts=a.restart,
                        threads=a.threads, contexts=a.contexts, horizons=a.horizons,
                        seed=a.seed, restart_t_min=a.restart_from,
                        restart_stride=a.restart_stride, max_bytes=a.max_bytes)
        print(f"results: {path}")


def add_parser(sub) -> None:
    e = sub.add_parser("evaluate", help="one-step and k-step errors vs context length T")
    e.add_argument("--run", required=True, metavar="RUN")
    e.add_argument("--dataset", required=True, nargs="+", metavar="EVALDIR")
    e.add_argument("--out", required=True, metavar="RESULTS", help="results directory")
    e.add_argument("--checkpoint", help="a checkpoint file other than RUN/ckpt.pt")
    e.add_argument("--batch-size", type=int, default=512,
                   help="trajectories per batch (at most; --max-bytes may ask for fewer)")
    e.add_argument("--max-bytes", type=size, default=0, metavar="SIZE",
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
    e.add_argument("--no-progress", action="store_true", help="no progress bars")
    e.set_defaults(func=run)

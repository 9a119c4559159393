"""``l2world bench WHAT``: a benchmark; prints its JSON and writes it to --out
(docs/benchmarks.md)."""

from __future__ import annotations

import json


def run(a) -> None:
    from l2world.bench.run import run_bench
    result = run_bench(a.what, a)
    text = json.dumps(result, indent=1)
    print(text)
    if a.out:
        with open(a.out, "w") as f:
            f.write(text + "\n")


def add_parser(sub) -> None:
    from l2world.bench.args import add_bench_args
    b = sub.add_parser("bench", help="benchmarks; print and write JSON")
    b.add_argument("what", choices=["generate", "gsa", "train", "maze", "maze-generate", "model",
                                       "vae", "stage2", "frame-store"])
    b.add_argument("--out", help="write the JSON here")
    b.add_argument("--scale", type=float, default=1.0, help="generate: dataset scale")
    b.add_argument("--workers", type=int, default=2, help="generate: workers")
    b.add_argument("--steps", type=int, default=20, help="train: timed steps")
    b.add_argument("--preset", nargs="+", default=["cartpole"], help="train: presets")
    b.add_argument("--no-compile", action="store_true", help="train: eager only")
    add_bench_args(b)
    b.set_defaults(func=run)

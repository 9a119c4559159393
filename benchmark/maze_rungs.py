"""Choosing the top-down rung by the ideal learners, before any training: for every maze size N,
window W and behaviour B, generate the unseen eval set of `custom-e256-n<N>-l1000-f256000`
(16 new mazes, one 1000-step trajectory each, `--view topdown-raw --window W --behaviour B`)
and print, at targets t >= T_MIN, the reference learners' normalised MSE (mean over envs,
`maze_references.measure`), the fractions of targets by recall tag (at T_MIN = 101 those of the
manifest's `revisits.t_ge_101`), and memory's worth per target: ideal(w=10) - ideal(all) and ideal(w=100) - ideal(all), per number (the loss's unit)
and, for w=100, per frame (x D = 3 W^2 numbers). Rows also go to OUT/rungs.json.

    python benchmark/maze_rungs.py OUT [T_MIN]

docs/maze-datasets.md, "Choosing the rung by the ideal learners", has the table and the command.
"""

import json
import sys
import time
from pathlib import Path

from maze_references import measure

from l2world.data.maze_sets import custom_name, eval_name
from l2world.data.maze_topdown import BEHAVIOURS, generate_topdown

SIZES, WINDOWS = (9, 11, 15), (3, 5, 7)
COLUMNS = ("mse_copy_last", "mse_ideal_w1", "mse_ideal_w10", "mse_ideal_w100", "mse_ideal_all",
           "mse_recall")


def rung(out: Path, n: int, window: int, behaviour: str, t_min: int) -> dict:
    name = eval_name(custom_name(256, 1000, 256000, maze_size=n), "unseen")
    t0 = time.perf_counter()
    root = generate_topdown(name, out / f"n{n}-w{window}-{behaviour}", view="topdown-raw",
                            window=window, behaviour=behaviour, progress=False)
    seconds = time.perf_counter() - t0
    r = measure(str(root), t_min)
    revisits = json.loads((root / "manifest.json").read_text())["revisits"]
    return {"maze_size": n, "window": window, "behaviour": behaviour, "dataset": name,
            "t_min": t_min, "generate_seconds": round(seconds, 1), **r,
            "manifest_revisits": revisits}


def table(rows: list[dict]) -> str:
    head = ("| N | W | behaviour | copy-last | w=1 | w=10 | w=100 | all | recall | "
            "new / recent / old | w=10 - all | w=100 - all | w=100 - all, x D |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        mse = [f"{r['mse'][c][0]:.3g}" for c in COLUMNS]
        tags = " / ".join(f"{r['tags'][t][0]:.2f}" for t in ("new", "recent", "old"))
        worth = [f"{m:.3g} ± {ci:.2g}" for m, ci in (r["worth"][w] for w in (10, 100))]
        worth.append(f"{r['worth'][100][0] * 3 * r['window'] ** 2:.3g}")
        lines.append(f"| {r['maze_size']} | {r['window']} | {r['behaviour']} | "
                     + " | ".join(mse + [tags] + worth) + " |")
    return "\n".join(lines)


def main(out: str, t_min: int = 101) -> None:
    out = Path(out)
    rows = [rung(out, n, w, b, t_min) for n in SIZES for w in WINDOWS for b in BEHAVIOURS]
    (out / "rungs.json").write_text(json.dumps(rows, indent=1))
    print(f"targets t >= {t_min}; normalised MSE, mean over 16 unseen envs; "
          "memory's worth: mean ± 95 % CI over envs")
    print(table(rows))


if __name__ == "__main__":
    main(sys.argv[1], *map(int, sys.argv[2:3]))

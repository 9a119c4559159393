"""Track a maze run's memory metrics over training (issue 18: recall emerges late and can fade,
so a run is judged at many checkpoints, by controls, not by its loss curve).

For every checkpoint of RUN (``snapshots/step-*.pt`` and ``ckpt.pt``) not yet evaluated, run
``l2world evaluate --restart 1 10 100`` on DATASET (a top-down raw set, so the reference
learners and recall tags are written), then print and write RESULTS/track-<run>.json with, per
step, over targets t >= 101, per env first then over envs (95 % CI):
  mse                  the model's normalised MSE
  restart100_cost      (mse restarted 100 back - mse) / mse, paired on the control's positions
  old_over_new         error on recallable-old targets / on new ones (<= 0.5: recall)
  gain_captured        (mse@w100 - mse) / (ideal w=100 - ideal all): the long-memory gain taken
``paired(A_FILES, B_FILES)``: B's mse minus A's, paired per env (two runs on one set).

    python benchmark/maze_memory_track.py RUN DATASET RESULTS [--watch SECONDS] [--every N]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from l2world.eval.control import horizon_control
from l2world.eval.findings import _env_means, _paired, _ratio
from l2world.eval.references import error_by_tag, ideal_name
from l2world.eval.results import read_results

LATE, W = 101, 100


def checkpoints(run: Path, every: int) -> list[tuple[int, Path]]:
    snaps = sorted((int(p.stem.split("-")[1]), p) for p in (run / "snapshots").glob("step-*.pt"))
    return [(s, p) for s, p in snaps if s % every == 0]


def evaluate(run: Path, ckpt: Path, dataset: Path, out: Path) -> None:
    subprocess.run(["l2world", "evaluate", "--run", str(run), "--checkpoint", str(ckpt),
                    "--dataset", str(dataset), "--out", str(out), "--restart", "1", "10", "100",
                    "--threads", "1", "--batch-size", "16", "--contexts", "1",
                    "--horizons", "1", "--no-progress"], check=True)


def summary(files: list[Path]) -> dict:
    res = read_results(files)
    model, dataset = res["model"][0], res["dataset"][0]
    t_max = int(res["t"].max())
    full = _env_means(res, model, dataset, "mse", LATE, t_max)
    hc = {r["w"]: r for r in horizon_control(res, "mse")}
    out = {"mse": _mean_ci(full)}
    if W in hc:
        r = hc[W]
        out["restart100_cost"] = (float(-r["mean"] / r["full"]), float(r["ci"] / r["full"]))
        ideal = {k: _env_means(res, model, dataset, ideal_name(k), LATE, t_max) for k in (W, None)}
        gain = {e: -v for e, v in r["per_env"].items()}
        out["gain_captured"] = _ratio(gain, {e: v - ideal[None][e] for e, v in ideal[W].items()})
    tags = error_by_tag(res, "mse", model, dataset, LATE)
    if tags:
        out["old_over_new"] = _ratio(tags["old"]["per_env"], tags["new"]["per_env"])
        out["mse_by_tag"] = {k: v["mean"] for k, v in tags.items()}
    return out


def paired(files_a: list[Path], files_b: list[Path]) -> tuple[float, float, int] | None:
    """Run B's MSE minus run A's over targets t >= 101, per env, paired on the envs both were
    evaluated on: (mean, 95 % CI, envs); > 0: A is better (the demo's "many (long) better than
    short" with A = many, B = short)."""
    def means(files):
        res = read_results(files)
        return _env_means(res, res["model"][0], res["dataset"][0], "mse", LATE,
                          int(res["t"].max()))
    return _paired(means(files_a), means(files_b), -1.0)


def _mean_ci(d: dict) -> tuple[float, float]:
    v = np.array(list(d.values()))
    return float(v.mean()), float(1.96 * v.std(ddof=1) / np.sqrt(len(v)))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path)
    p.add_argument("dataset", type=Path)
    p.add_argument("results", type=Path)
    p.add_argument("--watch", type=float, default=0, help="poll for new snapshots every S s "
                   "until the run's final step is evaluated")
    p.add_argument("--every", type=int, default=1, help="only snapshots at multiples of N")
    a = p.parse_args()
    cfg = json.loads((a.run / "config.json").read_text())["run"]["optim"]
    final = cfg["max_steps"]
    track, path = {}, a.results / f"track-{a.run.name}.json"
    if path.exists():
        track = {int(k): v for k, v in json.loads(path.read_text()).items()}
    while True:
        for step, ckpt in checkpoints(a.run, a.every):
            if step in track:
                continue
            sub = a.results / f"step{step:07d}"
            evaluate(a.run, ckpt, a.dataset, sub)
            track[step] = summary(sorted(sub.glob("*.parquet")))
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(track, indent=1))
            print(step, json.dumps(track[step]), flush=True)
        if not a.watch or final in track:
            break
        time.sleep(a.watch)


if __name__ == "__main__":
    sys.exit(main())

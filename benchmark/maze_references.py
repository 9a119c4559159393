"""The reference learners of a top-down raw maze set (eval.references), from the data alone:
mean normalised MSE at targets t >= T_MIN (per env first, then over envs, as the report), the
recall learner's exact fraction, the recall tags' fractions, and the time taken.

    python benchmark/maze_references.py DATASET [T_MIN]

docs/results.md, "Ideal learners of the top-down rung", has the numbers and the command.
"""

import sys
import time

import numpy as np

from l2world.data.format import ShardedDataset
from l2world.data.revisits import TAGS, recall_tag
from l2world.data.spec import spec_of
from l2world.eval.references import LAG, RECALL, ideal_name, reference_errors
from l2world.eval.stats import env_mean_ci
from l2world.data.batches import gather


def measure(path: str, t_min: int = 101) -> dict:
    """The numbers above for the set at ``path``: {"name", "n_traj", "steps", "n_envs",
    "seconds", "mse": {metric: (mean, ci)}, "exact", "tags": {tag: (fraction, exact)},
    "worth": {w: (mean, ci)}}; worth: memory's worth, mse_ideal_w<w> - mse_ideal_all, w = 10, 100
    (paired per target, CI over envs)."""
    ds = ShardedDataset(path)
    spec = spec_of(ds.manifest, path)
    b = gather(ds, np.arange(len(ds)), None, 0, ["obs", "action", "pose", "task_id"])
    copy = (((b["obs"][:, :-1] - b["obs"][:, 1:]) / np.asarray(spec.obs_scale)) ** 2).mean(-1)
    t0 = time.perf_counter()
    ref = reference_errors(b["obs"], b["action"], b["pose"], ds.manifest["config"]["window"],
                           spec.obs_scale)
    seconds = time.perf_counter() - t0
    late = np.arange(copy.shape[1]) + 1 >= t_min
    env = np.broadcast_to(b["task_id"][:, None], copy.shape)[:, late].ravel()
    mse = {name: env_mean_ci(env, v[:, late].ravel())[:2]
           for name, v in {"mse_copy_last": copy, **ref}.items() if name != LAG}
    exact = ref[RECALL][:, late] == 0
    tag = recall_tag(ref[LAG][:, late].astype(np.int64))
    return {"name": ds.manifest["name"], "n_traj": len(ds), "steps": b["obs"].shape[1],
            "n_envs": len(set(env.tolist())), "seconds": seconds, "mse": mse,
            "exact": float(exact.mean()),
            "tags": {n: (float(np.mean(tag == i)), float(exact[tag == i].mean()))
                     for i, n in enumerate(TAGS)},
            "worth": {w: env_mean_ci(env, (ref[ideal_name(w)] - ref[ideal_name(None)])[:, late]
                                     .ravel())[:2] for w in (10, 100)}}


def main(path: str, t_min: int = 101) -> None:
    r = measure(path, t_min)
    print(f"{r['name']}: {r['n_traj']} trajectories x {r['steps']} steps, {r['n_envs']} envs; "
          f"references in {r['seconds']:.1f} s; targets t >= {t_min}")
    print("| predictor of the next window | normalised MSE (95 % CI over envs) |\n|---|---|")
    for name, (mean, ci) in r["mse"].items():
        print(f"| `{name}` | {mean:.4g} ± {ci:.2g} |")
    print(f"recall learner exact on {r['exact']:.1%} of targets; tags: "
          + ", ".join(f"{n} {f:.1%} (exact {e:.1%})" for n, (f, e) in r["tags"].items()))

if __name__ == "__main__":
    main(sys.argv[1], *map(int, sys.argv[2:3]))

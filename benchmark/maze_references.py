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
from l2world.eval.references import LAG, RECALL, reference_errors
from l2world.eval.stats import env_mean_ci
from l2world.train.data import gather


def main(path: str, t_min: int = 101) -> None:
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
    print(f"{ds.manifest['name']}: {len(ds)} trajectories x {b['obs'].shape[1]} steps, "
          f"{len(set(env.tolist()))} envs; references in {seconds:.1f} s; targets t >= {t_min}")
    print("| predictor of the next window | normalised MSE (95 % CI over envs) |\n|---|---|")
    for name, v in {"mse_copy_last": copy, **ref}.items():
        if name != LAG:
            mean, ci, _ = env_mean_ci(env, v[:, late].ravel())
            print(f"| `{name}` | {mean:.4g} ± {ci:.2g} |")
    exact = ref[RECALL][:, late] == 0
    tag = recall_tag(ref[LAG][:, late].astype(np.int64))
    print(f"recall learner exact on {exact.mean():.1%} of targets; tags: "
          + ", ".join(f"{n} {np.mean(tag == i):.1%} (exact {exact[tag == i].mean():.1%})"
                      for i, n in enumerate(TAGS)))


if __name__ == "__main__":
    main(sys.argv[1], *map(int, sys.argv[2:3]))

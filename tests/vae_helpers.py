"""A tiny synthetic image frame set in the l2world format (no renderer: fast, learnable):
each trajectory is a coloured square moving over a two-colour gradient."""

from pathlib import Path

import numpy as np

from l2world.data.format import FORMAT, SCHEMA_VERSION, begin_dataset, write_json_atomic, write_shard
from l2world.data.spec import maze_spec


def frames_set(root: Path, n_traj: int = 6, traj_len: int = 20, res: int = 16,
               shard_traj: int = 4, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    begin_dataset(root, {"format": FORMAT, "kind": "maze", "name": "synthetic", "seed": seed})
    write_json_atomic(root / "tasks.json", {"tasks": [{"index": i} for i in range(n_traj)]})
    yy, xx = np.mgrid[0:res, 0:res] / (res - 1)
    entries = []
    for s, a in enumerate(range(0, n_traj, shard_traj)):
        n = min(shard_traj, n_traj - a)
        frames = np.zeros((n, traj_len, res, res, 3), np.float32)
        for i in range(n):
            c0, c1, sq = rng.uniform(0, 1, (3, 3))
            pos = rng.integers(0, res - 4, 2)
            vel = rng.integers(-1, 2, 2)
            for t in range(traj_len):
                img = c0 * yy[..., None] + c1 * xx[..., None] * 0.5
                y, x = (pos + vel * t) % (res - 4)
                img[y:y + 4, x:x + 4] = sq
                frames[i, t] = img
        arrays = {"frames": (np.clip(frames, 0, 1) * 255).astype(np.uint8),
                  "action": rng.integers(0, 17, (n, traj_len)).astype(np.uint8),
                  "reward": rng.normal(size=(n, traj_len)).astype(np.float32),
                  "env_index": np.arange(a, a + n, dtype=np.int32)}
        entries.append(write_shard(root, s, arrays))
    write_json_atomic(root / "manifest.json", {
        "format": FORMAT, "schema_version": SCHEMA_VERSION, "kind": "maze", "name": "synthetic",
        "split": "train", "config": {"traj_len": traj_len, "n_envs": n_traj,
                                      "n_trajectories": n_traj, "resolution": res},
        "tasks_file": "tasks.json", "spec": maze_spec(res).to_dict(), "shards": entries})
    return root

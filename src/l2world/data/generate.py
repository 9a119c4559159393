"""Parallel, deterministic, resumable cart-pole generation (``l2world generate cartpole``).

Trajectory ``i`` draws all its randomness from its own generator (seed, set, i), so the bytes
are identical whatever the number of workers or the shard size. Finished shards are kept across
runs; partial ones are redone (``data.pool``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from l2world.data import cartpole
from l2world.data.format import FORMAT, SCHEMA_VERSION, DatasetError, read_json
from l2world.data.spec import CARTPOLE_ENV_TABLE, cartpole_spec
from l2world.data.writer import DatasetWriter

SHARD_TRAJ = 2048  # trajectories per shard: 410K steps, ~9 MB


def generate_cartpole(name: str, out: str | Path, scale: float = 1.0, seed: int = 0,
                      workers: int = 1, shard_traj: int = SHARD_TRAJ,
                      progress: bool = True) -> Path:
    """Generate the named cart-pole set into ``out``; returns the directory."""
    spec = cartpole.get_spec(name)
    if not (scale > 0 and np.isfinite(scale)):
        raise DatasetError(f"--scale must be a positive number, got {scale}")
    if workers < 1:
        raise DatasetError(f"--workers must be >= 1, got {workers}")
    info = cartpole.describe(spec, seed, scale)
    request = {"format": FORMAT, "schema_version": SCHEMA_VERSION, "kind": "cartpole",
               "name": name, "seed": seed, "scale": scale, "shard_traj": shard_traj,
               "seeding": "per-trajectory"}  # sets of the per-shard scheme are not resumed
    w = DatasetWriter(out, request, "cartpole", name, spec.split, CARTPOLE_ENV_TABLE)
    if w.begin():
        return w.root

    table = cartpole.env_table(spec, seed)
    ids = cartpole.env_ids(table)
    envs = [{"index": i, "id": int(e), **dict(zip(("gravity", "masscart", "masspole", "length"),
                                                  map(float, p)))}
            for i, (e, p) in enumerate(zip(ids, table))]
    w.write_env_table({"scope": cartpole.get_spec(spec.env_source).scope, "envs": envs})
    overlap = cartpole.overlap_with_training_sets(ids, seed)
    if spec.unseen and any(overlap.values()):
        raise DatasetError(f"{name}: environments overlap a training set: {overlap}")

    w.write_shards(cartpole.generate_shard, (name, seed, scale), info["n_trajectories"],
                   shard_traj, cartpole.TRAJ_LEN, workers, progress, desc=f"generate {name}")
    return w.finish(info, cartpole_spec(), {"envs_file": CARTPOLE_ENV_TABLE.file,
                                            "env_overlap_with_training_sets": overlap})


def load_env_table(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(env ids [E], params [E, 4]) from an envs.json file or a dataset directory holding one."""
    path = Path(path)
    envs = read_json(path / "envs.json" if path.is_dir() else path)["envs"]
    ids = np.array([e["id"] for e in envs], dtype=np.int64)
    params = np.array([[e["gravity"], e["masscart"], e["masspole"], e["length"]] for e in envs])
    return ids, params

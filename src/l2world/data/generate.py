"""Parallel, deterministic, resumable dataset generation (``l2world generate``).

Shard ``k`` depends only on (dataset, seed, scale, k), so the bytes are identical whatever the
number of workers. Finished shards are kept across runs; partial ones are redone.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from l2world import __version__
from l2world.data import cartpole
from l2world.data.format import (FORMAT, SCHEMA_VERSION, DatasetError, begin_dataset,
                                 finished_shard, read_json, write_json_atomic, write_shard)

SHARD_TRAJ = 2048  # trajectories per shard: 410K steps, ~9 MB


def _shard_ranges(n: int, size: int) -> list[tuple[int, int]]:
    return [(s, min(s + size, n)) for s in range(0, n, size)]


def _work(args) -> tuple[int, dict]:
    root, name, seed, scale, shard, start, stop = args
    spec = cartpole.get_spec(name)
    arrays = cartpole.generate_shard(spec, seed, scale, shard, start, stop)
    return shard, write_shard(Path(root), shard, arrays)


def generate_cartpole(name: str, out: str | Path, scale: float = 1.0, seed: int = 0,
                      workers: int = 1, shard_traj: int = SHARD_TRAJ,
                      progress: bool = True) -> Path:
    """Generate the named cart-pole set into ``out``; returns the directory."""
    spec = cartpole.get_spec(name)
    if not (scale > 0 and np.isfinite(scale)):
        raise ValueError(f"--scale must be a positive number, got {scale}")
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    root = Path(out)
    info = cartpole.describe(spec, seed, scale)
    request = {"format": FORMAT, "schema_version": SCHEMA_VERSION, "kind": "cartpole",
               "name": name, "seed": seed, "scale": scale, "shard_traj": shard_traj}
    if begin_dataset(root, request):
        return root

    table = cartpole.env_table(spec, seed)
    ids = cartpole.env_ids(table)
    envs = [{"index": i, "id": int(e), **dict(zip(("gravity", "masscart", "masspole", "length"),
                                                  map(float, p)))}
            for i, (e, p) in enumerate(zip(ids, table))]
    scope = cartpole.get_spec(spec.env_source).scope
    write_json_atomic(root / "envs.json", {"scope": scope, "envs": envs})
    overlap = cartpole.overlap_with_training_sets(ids, seed)
    if spec.unseen and any(overlap.values()):
        raise DatasetError(f"{name}: environments overlap a training set: {overlap}")

    ranges = _shard_ranges(info["n_trajectories"], shard_traj)
    entries = {k: e for k in range(len(ranges)) if (e := finished_shard(root, k)) is not None}
    todo = [(str(root), name, seed, scale, k, a, b)
            for k, (a, b) in enumerate(ranges) if k not in entries]
    t0 = time.perf_counter()
    done_steps = sum(e["n_trajectories"] for e in entries.values()) * cartpole.TRAJ_LEN
    bar = tqdm(total=info["n_steps"], initial=done_steps, unit="step", unit_scale=True,
               desc=f"generate {name}", disable=not progress, dynamic_ncols=True)
    with bar:
        if workers == 1 or len(todo) <= 1:
            results = map(_work, todo)
            for k, entry in results:
                entries[k] = entry
                bar.update(entry["n_trajectories"] * cartpole.TRAJ_LEN)
        else:
            with mp.get_context("spawn").Pool(min(workers, len(todo))) as pool:
                for k, entry in pool.imap_unordered(_work, todo):
                    entries[k] = entry
                    bar.update(entry["n_trajectories"] * cartpole.TRAJ_LEN)
    manifest = {
        "format": FORMAT,
        "schema_version": SCHEMA_VERSION,
        "kind": "cartpole",
        "name": name,
        "split": spec.split,
        "l2world_version": __version__,
        "config": info,
        "envs_file": "envs.json",
        "env_overlap_with_training_sets": overlap,
        "shards": [entries[k] for k in range(len(ranges))],
        "generation_seconds": round(time.perf_counter() - t0, 3),
        "workers": workers,
    }
    write_json_atomic(root / "manifest.json", manifest)
    return root


def load_env_table(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(env ids [E], params [E, 4]) from an envs.json file or a dataset directory holding one."""
    path = Path(path)
    envs = read_json(path / "envs.json" if path.is_dir() else path)["envs"]
    ids = np.array([e["id"] for e in envs], dtype=np.int64)
    params = np.array([[e["gravity"], e["masscart"], e["masspole"], e["length"]] for e in envs])
    return ids, params

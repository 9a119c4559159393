"""One shard-pool generator for every dataset family (cart-pole, maze).

A family gives a picklable ``make_shard(*args, start, stop) -> arrays`` that builds
trajectories [start, stop) of its set from nothing but its arguments; this module cuts the
set into shards, keeps the shards a killed run finished, writes the others (serially when
``workers == 1``, else on a spawned process pool) with a progress bar, and returns their
manifest entries in shard order.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from collections.abc import Callable
from contextlib import nullcontext
from pathlib import Path

from tqdm import tqdm

from l2world.data.format import finished_shard, write_shard


def shard_ranges(n: int, size: int) -> list[tuple[int, int]]:
    """[start, stop) of each shard of ``size`` trajectories (the last may be shorter)."""
    return [(s, min(s + size, n)) for s in range(0, n, size)]


def _job(job) -> tuple[int, dict]:
    make_shard, root, args, k, start, stop = job
    return k, write_shard(Path(root), k, make_shard(*args, start, stop))


def write_shards(root: Path, make_shard: Callable, args: tuple, n_traj: int, shard_traj: int,
                 traj_len: int, workers: int = 1, progress: bool = True, desc: str = "",
                 unit: str = "step", only: range | None = None) -> tuple[list[dict], float]:
    """Write every missing shard of a set of ``n_traj`` trajectories of ``traj_len`` steps
    (only the shards whose index is in ``only``, if given: one part of the set, ``data.parts``);
    returns (manifest entries of those shards in order, seconds spent on the missing ones)."""
    ranges = shard_ranges(n_traj, shard_traj)
    mine = range(len(ranges)) if only is None else only
    entries = {k: e for k in mine if (e := finished_shard(root, k)) is not None}
    todo = [(make_shard, str(root), args, k, *ranges[k]) for k in mine if k not in entries]
    t0 = time.perf_counter()
    bar = tqdm(total=sum(ranges[k][1] - ranges[k][0] for k in mine) * traj_len, unit=unit, unit_scale=True, desc=desc,
               initial=sum(e["n_trajectories"] for e in entries.values()) * traj_len,
               disable=not progress, dynamic_ncols=True)
    serial = workers == 1 or len(todo) <= 1
    pool = nullcontext() if serial else mp.get_context("spawn").Pool(min(workers, len(todo)))
    with bar, pool:
        for k, entry in map(_job, todo) if serial else pool.imap_unordered(_job, todo):
            entries[k] = entry
            bar.update(entry["n_trajectories"] * traj_len)
    return [entries[k] for k in mine], time.perf_counter() - t0

"""Where ``l2world generate`` runs: ``--engine local`` (this process and its ``--workers``
pool) or ``--engine ray`` (one Ray task per part ``I/N`` of ``data.parts``, then ``join``).

With ray, the driver holds the output directory's lock and every task writes its part into
that one directory (the parts' shards are disjoint; ``data.parts``), with ``--workers``
processes and as many of Ray's CPUs; when all N parts are there the driver joins them in place
into the bytes of a local run (``join_parts``: all but the manifest's run fields). N is
``--parts``, else the N of parts already in the directory, else min(shards, cluster CPUs //
workers). A killed run is resumed by the same command: finished parts (their part file is
there) are not run again, an unfinished part keeps its finished shards. The cluster is the
one at ``--address`` (``ray start --head`` on one machine, ``ray start --address ...`` on the
others; the directory must be on a file system all of them see), else a local one started for
the run on this process's CPUs, else the one this process is already connected to.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import os
from pathlib import Path
from typing import Callable

from tqdm import tqdm

from l2world.data.format import DatasetError
from l2world.data.parts import finished_parts, join_parts, part_file
from l2world.errors import L2WorldError

ENGINES = ("local", "ray")


def _ray():
    try:
        import ray
    except ImportError:
        raise L2WorldError("--engine ray needs Ray: pip install 'l2world[cluster]'") from None
    return ray


def choose_parts(root: Path, n_shards: int, parts: int | None, cpus: int, workers: int) -> int:
    """N: ``parts``, else that of the parts already in ``root``, else min(shards, cpus //
    workers); a rerun asking for another N than the parts there is refused."""
    found = finished_parts(root)
    if len(found) > 1:
        raise DatasetError(f"{root}: holds parts of several N ({sorted(found)}); remove the "
                           "part files of all but one")
    if found and parts not in (None, *found):
        raise DatasetError(f"{root}: holds parts of N = {min(found)}; rerun with --parts "
                           f"{min(found)} (or without --parts) to resume")
    n = parts if parts is not None else min(found) if found else min(n_shards,
                                                                   max(1, cpus // workers))
    if not 1 <= n <= n_shards:
        raise DatasetError(f"--parts {n}: the set has {n_shards} shards; use 1 <= N <= "
                           f"{n_shards}")
    return n


def _task_error(ray, e: Exception) -> Exception:
    """The l2world error a part raised (the CLI prints it in one line), else ``e`` itself."""
    cause = getattr(e, "cause", None)
    return cause if isinstance(e, ray.exceptions.RayTaskError) and isinstance(
        cause, L2WorldError) else e


@contextlib.contextmanager
def _ray_cluster(address: str | None, cpus_each: int):
    """Connect to the cluster at ``address`` (else start a local one on this process's CPUs,
    unless this process is connected already); yields (cluster CPUs, map over it)."""
    ray = _ray()
    started = not ray.is_initialized()
    if started and address:
        ray.init(address=address)
    elif started:
        ray.init(num_cpus=len(os.sched_getaffinity(0)), include_dashboard=False)
    try:
        most = max((n["Resources"].get("CPU", 0) for n in ray.nodes() if n["Alive"]), default=0)
        if cpus_each > most:
            raise DatasetError(f"--workers {cpus_each}: no node of the Ray cluster has that "
                               f"many CPUs (most: {most:g})")
        yield int(ray.cluster_resources().get("CPU", 1)), functools.partial(_ray_map, ray,
                                                                            cpus_each)
    finally:
        if started:
            ray.shutdown()


def _ray_map(ray, cpus_each: int, run: Callable, items: list,
             done: Callable[[object], None]) -> None:
    """``run(item)`` for every item, one Ray task each with ``cpus_each`` CPUs; ``done(item)``
    as each ends; the first failure cancels the rest and is raised."""
    task = ray.remote(num_cpus=cpus_each)(_call)
    pending = {task.remote(run, item): item for item in items}
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        item = pending.pop(ready[0])
        try:
            ray.get(ready[0])
        except Exception as e:
            for ref in pending:
                ray.cancel(ref)
            raise _task_error(ray, e) from None
        done(item)


_CLUSTERS = {"ray": _ray_cluster}  # engine -> cluster(address, cpus per task)


def generate_in_parts(generate: Callable, root: str | Path, n_shards: int,
                      parts: int | None = None, engine: str = "ray", address: str | None = None,
                      workers: int = 1, progress: bool = True, desc: str = "generate") -> Path:
    """Write a set as parts I/N on ``engine`` and join them in ``root``; returns ``root``.
    ``generate(part=(I, N))`` writes part I/N into ``root`` (``part=None``: the whole set,
    called only to check a set that is already complete); ``n_shards``: its shard count."""
    root = Path(root)
    if engine not in _CLUSTERS:
        raise DatasetError(f"--engine {engine!r}: valid engines are {', '.join(ENGINES)}")
    if (root / "manifest.json").exists():
        return generate(part=None)  # checks the request, returns at once
    with _CLUSTERS[engine](address, workers) as (cpus, run_all):
        n = choose_parts(root, n_shards, parts, cpus, workers)
        finished = finished_parts(root).get(n, set())
        todo = [(i, n) for i in range(1, n + 1) if i not in finished]
        with tqdm(total=n, initial=n - len(todo), unit="part", desc=f"{desc} on {engine}",
                  disable=not progress, dynamic_ncols=True) as bar:
            run_all(functools.partial(_part, generate), todo, lambda _: bar.update(1))
    missing = [part_file(p) for p in todo if not (root / part_file(p)).exists()]
    if missing:
        raise DatasetError(f"{root}: parts ended without writing {', '.join(missing)}")
    return join_parts([root])


def _call(run: Callable, item) -> None:
    run(item)


def _part(generate: Callable, part: tuple[int, int]) -> None:
    generate(part=part)


def _from_fields(generate: Callable, fields: dict, part: tuple[int, int] | None) -> Path:
    """``generate`` on the CLI's arguments ``fields`` with ``--part I/N`` (or none)."""
    return generate(argparse.Namespace(**fields, part=None if part is None else
                                       f"{part[0]}/{part[1]}"))


def generate_from_args(a) -> Path:
    """``l2world generate ... --engine E`` (E other than local); ``a`` as the CLI parses it."""
    if a.kind != "maze" or a.view != "first-person":
        raise DatasetError(f"--engine {a.engine}: only first-person maze sets are written in "
                           "parts (--part) so far; use --engine local")
    if a.part is not None:
        raise DatasetError(f"--engine {a.engine} runs every part itself; drop --part "
                           f"{a.part}")
    from l2world.data.maze import generate_maze_from_args, maze_name_from_args, shard_count
    name = maze_name_from_args(a)
    fields = {k: v for k, v in vars(a).items() if k not in ("func", "part")}
    fields["no_progress"] = True  # the driver shows parts done out of N
    generate = functools.partial(_from_fields, generate_maze_from_args, fields)
    return generate_in_parts(generate, a.out, shard_count(name, a.scale), a.parts, a.engine,
                             a.address, a.workers, not a.no_progress, f"generate {name}")


def generate_with_engine(a, local: Callable) -> None:
    """``l2world generate``: ``local(a)`` for ``--engine local``, else the parts on the engine."""
    if a.engine == "local":
        for flag in ("parts", "address"):
            if getattr(a, flag, None) is not None:
                raise DatasetError(f"--{flag} applies to --engine ray only")
        local(a)
        return
    print(f"dataset ready: {generate_from_args(a)}")

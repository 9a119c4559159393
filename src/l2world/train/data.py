"""Training batches from a memory-mapped dataset, in a seeded order that is a pure function of
the step: batch ``s`` depends only on (seed, s), so a resumed run needs nothing but its step.

``BatchLoader(workers=W > 0)`` computes the same batches in W spawned worker processes, each
holding its own lazily mapped view of the dataset, ``W * prefetch`` steps ahead of the trainer.
Workers run one numpy/BLAS thread each and never import torch; they ignore Ctrl-C (the trainer
handles it and shuts them down) and exit on their own if the trainer dies.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import signal
import sys
import time
import traceback
from contextlib import contextmanager

import numpy as np

from l2world.data.batches import gather
from l2world.data.format import ShardedDataset
from l2world.errors import L2WorldError

ONE_THREAD = {k: "1" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                               "NUMEXPR_NUM_THREADS", "NUMBA_NUM_THREADS")}


def batch_indices(n: int, batch_size: int, seed: int, step: int) -> np.ndarray:
    """Trajectory indices of batch ``step``: consecutive slices of epoch-wise permutations."""
    pos = np.arange(step * batch_size, (step + 1) * batch_size, dtype=np.int64)
    epochs = pos // n
    out = np.empty_like(pos)
    for e in np.unique(epochs):
        sel = epochs == e
        out[sel] = np.random.default_rng([seed, int(e)]).permutation(n)[pos[sel] % n]
    return out


class BatchLoader:
    """``get(step) -> (batch, wait_s)``: windows of ``seq_len`` steps of ``keys`` for batch
    ``step`` (numpy arrays, [B, L, ...] or [B] for per-trajectory keys; uint8 frames stay
    uint8), and the seconds the caller waited for them. Window starts are uniform in
    [0, traj_len - seq_len]. ``workers > 0``: batches come from worker processes, prefetched
    ``workers * prefetch`` steps ahead, identical to ``make(step)``. Use as a context manager
    (or call ``close``) so the workers are shut down on exit, error or Ctrl-C.

    ``rank`` of ``world`` ranks (data parallelism): only this rank's contiguous block of
    ``batch_size // world`` rows of the global batch is read, the rows (and window starts) it
    would get by slicing the whole batch."""

    def __init__(self, ds: ShardedDataset, keys, batch_size: int, seq_len: int, traj_len: int,
                 seed: int, workers: int = 0, prefetch: int = 2, rank: int = 0, world: int = 1):
        if workers < 0 or prefetch < 1:
            raise L2WorldError(f"loader: workers must be >= 0 and prefetch >= 1, got "
                               f"{workers} and {prefetch}")
        if not 0 <= rank < world or batch_size % world:
            raise L2WorldError(f"loader: rank {rank} of {world} ranks with a global batch of "
                               f"{batch_size} (must divide evenly)")
        self.ds, self.keys = ds, tuple(keys)
        self.batch_size, self.seq_len, self.traj_len, self.seed = batch_size, seq_len, traj_len, seed
        self.workers, self.prefetch = workers, prefetch
        self.rank, self.world = rank, world
        self._procs: list = []

    def epoch_of(self, step: int) -> float:
        return step * self.batch_size / len(self.ds)

    def make(self, step: int) -> dict[str, np.ndarray]:
        idx = batch_indices(len(self.ds), self.batch_size, self.seed, step)
        starts = None
        if self.seq_len < self.traj_len:
            rng = np.random.default_rng([self.seed, 7, step])
            starts = rng.integers(0, self.traj_len - self.seq_len + 1, len(idx))
        n = self.batch_size // self.world
        rows = slice(self.rank * n, (self.rank + 1) * n)  # drawn for all ranks, read for one
        return gather(self.ds, idx[rows], None if starts is None else starts[rows],
                      self.seq_len, self.keys)

    def get(self, step: int) -> tuple[dict[str, np.ndarray], float]:
        t0 = time.perf_counter()
        batch = self.make(step) if self.workers == 0 else self._from_workers(step)
        return batch, time.perf_counter() - t0

    @property
    def worker_pids(self) -> list[int]:
        return [p.pid for p in self._procs]

    def _start(self) -> None:
        ctx = mp.get_context("spawn")
        self._tasks, self._results = ctx.Queue(), ctx.Queue()
        self._asked: set[int] = set()  # steps sent to workers and not yet answered
        self._ready: dict[int, dict] = {}
        args = (str(self.ds.root), self.keys, self.batch_size, self.seq_len, self.traj_len,
                self.seed, self.rank, self.world, os.getpid())
        # a spawned child reads its thread counts at start, and inherits an ignored SIGINT
        # through exec, so a Ctrl-C that lands while it is still importing cannot kill it
        with _environ(ONE_THREAD), _sigint_ignored():
            for _ in range(self.workers):
                p = ctx.Process(target=_worker, args=(args, self._tasks, self._results),
                                daemon=True)
                p.start()
                self._procs.append(p)

    def _from_workers(self, step: int) -> dict[str, np.ndarray]:
        if not self._procs:
            self._start()
        for s in range(step, step + self.workers * self.prefetch):
            if s not in self._asked and s not in self._ready:
                self._tasks.put(s)
                self._asked.add(s)
        while step not in self._ready:
            try:
                s, ok, payload = self._results.get(timeout=1.0)
            except queue.Empty:
                if dead := [p.pid for p in self._procs if not p.is_alive()]:
                    raise RuntimeError(f"loader worker(s) {dead} died while step {step} "
                                       "was pending") from None
                continue
            self._asked.discard(s)
            if not ok:
                raise payload if isinstance(payload, L2WorldError) else RuntimeError(
                    f"loader worker failed on step {s}:\n{payload}")
            if s >= step:
                self._ready[s] = payload
        for s in [s for s in self._ready if s < step]:
            del self._ready[s]
        return self._ready.pop(step)

    def close(self) -> None:
        """Stop and reap every worker (terminated after a short grace); idempotent."""
        procs, self._procs = self._procs, []
        if not procs:
            return
        for _ in procs:
            self._tasks.put(None)
        deadline = time.monotonic() + 5.0
        for p in procs:
            p.join(max(0.0, deadline - time.monotonic()))
        for p in procs:
            if p.is_alive():
                p.terminate()
            p.join()
        for q in (self._tasks, self._results):
            q.cancel_join_thread()
            q.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return None

    def __del__(self):
        try:
            self.close()
        except Exception:  # interpreter shutdown: nothing left to clean up with
            pass


@contextmanager
def _sigint_ignored():
    try:
        old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread: children keep the default
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


@contextmanager
def _environ(values: dict[str, str]):
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _worker(args, tasks, results) -> None:
    """A loader worker: answers step numbers with (step, True, batch) or (step, False, error)
    until it reads None, or its parent is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the trainer's to handle
    results.cancel_join_thread()  # exit without flushing batches nobody will read
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)
    root, keys, batch_size, seq_len, traj_len, seed, rank, world, parent = args
    loader = BatchLoader(ShardedDataset(root), keys, batch_size, seq_len, traj_len, seed,
                         rank=rank, world=world)
    while True:
        try:
            step = tasks.get(timeout=2.0)
        except queue.Empty:
            if os.getppid() != parent:
                return
            continue
        if step is None:
            return
        try:
            results.put((step, True, loader.make(step)))
        except L2WorldError as e:
            results.put((step, False, e))
        except Exception:
            results.put((step, False, traceback.format_exc()))

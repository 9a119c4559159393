"""Training batches from a memory-mapped dataset, in a resumable, seeded order."""

from __future__ import annotations

import numpy as np
import torch

from l2world.data.format import ShardedDataset

STEP_KEYS = ("obs", "action", "reset", "terminated")


def gather(ds: ShardedDataset, idx: np.ndarray, start: np.ndarray | None, length: int,
           keys=STEP_KEYS) -> dict[str, np.ndarray]:
    """Rows ``idx`` (global trajectory indices), steps [start, start + length), for ``keys``.

    Reads only those rows from each shard's memory map."""
    out = {k: [None] * len(idx) for k in keys}
    shard_of = np.searchsorted(ds._starts, idx, side="right") - 1
    for s in np.unique(shard_of):
        sel = np.nonzero(shard_of == s)[0]
        shard = ds.shards[s]
        local = idx[sel] - shard.start
        order = np.argsort(local)  # memmap fancy indexing reads faster in order
        for k in keys:
            rows = shard.arrays[k][local[order]]
            for j, r in zip(sel[order], rows):
                out[k][j] = r
    if start is None:
        return {k: np.stack(v) for k, v in out.items()}
    return {k: np.stack([r[a:a + length] for r, a in zip(v, start)]) for k, v in out.items()}


class BatchOrder:
    """Epoch-wise shuffled trajectory order; ``state()`` / ``load()`` make it resumable."""

    def __init__(self, n: int, batch_size: int, seed: int):
        self.n, self.batch_size, self.seed = n, batch_size, seed
        self.epoch, self.pos = 0, 0
        self._perm = self._permutation(0)

    def _permutation(self, epoch: int) -> np.ndarray:
        return np.random.default_rng([self.seed, epoch]).permutation(self.n)

    def next(self) -> np.ndarray:
        idx = []
        while len(idx) < self.batch_size:
            if self.pos >= self.n:
                self.epoch, self.pos = self.epoch + 1, 0
                self._perm = self._permutation(self.epoch)
            take = self._perm[self.pos:self.pos + self.batch_size - len(idx)]
            idx.extend(take.tolist())
            self.pos += len(take)
        return np.array(idx, dtype=np.int64)

    def state(self) -> dict:
        return {"epoch": self.epoch, "pos": self.pos}

    def load(self, state: dict) -> None:
        self.epoch, self.pos = state["epoch"], state["pos"]
        self._perm = self._permutation(self.epoch)


def to_tensors(batch: dict[str, np.ndarray], device=None) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(np.ascontiguousarray(v)).to(device, non_blocking=True)
            for k, v in batch.items()}

"""Windows of trajectories read from a memory-mapped dataset, and their tensors: what training
batches (``train.data``), evaluation and the diagnostics read a dataset with."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from l2world.data.format import ShardedDataset, require_finite

if TYPE_CHECKING:
    import torch


def gather(ds: ShardedDataset, idx: np.ndarray, start: np.ndarray | None, length: int,
           keys) -> dict[str, np.ndarray]:
    """Rows ``idx`` (global trajectory indices), steps [start, start + length), for ``keys``.

    Per-step keys ([N, T, ...]) are cut to the window on the memory map, so only ``length``
    steps of each row are read; per-trajectory keys ([N]) are kept. Floats read are checked
    finite (a DatasetError names the file)."""
    out = {k: [None] * len(idx) for k in keys}
    shard_of = np.searchsorted(ds._starts, idx, side="right") - 1
    for s in np.unique(shard_of):
        sel = np.nonzero(shard_of == s)[0]
        shard = ds.shards[s]
        local = idx[sel] - shard.start
        for k in keys:
            arr = shard.arrays[k]
            for j, row in zip(sel, local):
                if start is None or arr.ndim < 2:
                    out[k][j] = arr[row]
                else:
                    out[k][j] = arr[row, start[j]:start[j] + length]
                require_finite(out[k][j], ds.path(shard, k))
    return {k: np.stack(v) for k, v in out.items()}


def to_tensors(batch: dict[str, np.ndarray], device=None) -> dict[str, torch.Tensor]:
    """numpy -> torch on ``device``; uint8 frames stay uint8 (the model converts on the device)."""
    import torch
    out = {}
    for k, v in batch.items():
        if v.dtype.kind in "US":  # strings (task ids) stay numpy
            out[k] = v
            continue
        out[k] = torch.from_numpy(np.ascontiguousarray(v)).to(device, non_blocking=True)
    return out

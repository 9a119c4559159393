"""How much of an evaluation set ``evaluate`` holds at once (issue 21): trajectories per batch B,
steps per time chunk C, frames per encoder call E and result rows buffered R, fitted to a byte
budget from the dataset's manifest (bytes per step of every key read) and a probe of the model
on one trajectory (``TensorPeak``: its recurrent state and that state's growth per step, the
bytes ``prepare_inputs`` adds per step and its working memory per frame, the working memory of
one step and its errors).

What the budget covers: the memory of an evaluation that grows with the set, the batch or the
chunk. Not covered, the fixed cost: the interpreter, torch, numpy and pyarrow with their pools,
the model's weights, and the file pages of the memory-mapped set (page cache, reclaimable;
RssFile, not RssAnon). docs/metrics.md has the fixed cost measured.

The stream runs step by step with the state carried from chunk to chunk, so a chunk reads its C
steps, the W - 1 before it that the longest horizon-control restart w = W feeds and the k_max
after it that a forked rollout reads: S = C + W - 1 + k_max steps. For one batch (in bytes):

    rows      B x S x step bytes                       (the rows read)
    derived   B x S x derived bytes                    (what ``prepare_inputs`` adds: latents)
    encoder   E x encode bytes per frame               (``prepare_inputs`` on E frames at a time)
    state     B x 3 x state at step L                  (state, next state, a fork's copy)
    work      B x work bytes                           (one step and its errors: decode, SSIM)
    restarts  B x P x (2 x state at W + work + 3 x (step + derived) bytes), P = ceil(C / stride)
    results   B x (C + P) x metrics x ROW_BYTES        (the chunk's errors and rows)
              + C x metrics x STEP_BYTES
    writer    R x FLUSH_ROW_BYTES                      (the results writer's buffer of R rows)

That sum is of live bytes, and resident memory runs higher (glibc's heap keeps freed blocks for
reuse), so it is fitted to max_bytes / RESIDENT. C shrinks first (to MIN_CHUNK steps), then B
(to 1), then C again; E is at most ENCODE_BATCH and a quarter of that, R at most 2^20 rows and
an eighth; below one step of one trajectory the evaluation is refused. Results do not depend on
B, C or E beyond float rounding, and the peak RssAnon of a first-person evaluation stays within
fixed cost + max_bytes (tests/eval/test_memory.py).
"""

from __future__ import annotations

import math
import os
import re
import weakref
from dataclasses import dataclass

import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils._pytree import tree_leaves

DEFAULT_FRACTION = 0.5  # default budget: this share of the available RAM ...
FALLBACK_BYTES = 2 << 30  # ... or 2 GiB where the available RAM cannot be read
ROW_BYTES = 128  # per result row of a chunk: errors (float32, stacked, float64), row columns
FLUSH_ROW_BYTES = 512  # per row in the writer's buffer: columns, copies and pyarrow's pages
#                        when written (measured: +6-8 MiB at the first write of 16,384 rows)
STEP_BYTES = 1024  # per step and metric of a chunk: the tensor of a step's error (measured:
#                    5.7 MiB of RssAnon for 948 steps x 6 metrics)
RESIDENT = 3  # resident memory per estimated live byte: glibc's heap keeps freed blocks, and
#              first calls at new shapes allocate caches (measured 1.7-2.2x: +13.7-17.2 MiB of
#              RssAnon for an estimate of 8.0 MiB), so the estimate is fitted to max_bytes / 3
MIN_CHUNK = 128  # steps per chunk before the batch shrinks
ENCODE_BATCH = 512  # frames per prepare_inputs call at most (the image model's own batch)
MAX_FLUSH_ROWS = 1 << 20  # result rows buffered at most (the writer's default)
MIN_FLUSH_ROWS = 256


def available_bytes() -> int | None:
    """RAM available to this process: psutil's estimate if installed, else the free pages
    (``os.sysconf``; page cache not counted, so on the safe side); None if neither works."""
    try:
        import psutil
        return int(psutil.virtual_memory().available)
    except ImportError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def default_max_bytes() -> int:
    avail = available_bytes()
    return FALLBACK_BYTES if avail is None else int(avail * DEFAULT_FRACTION)


_UNITS = {"": 1, "k": 1 << 10, "m": 1 << 20, "g": 1 << 30, "t": 1 << 40}


def parse_bytes(text: str) -> int:
    """'2G', '512M', '1.5g', '4096' -> bytes (binary units, an optional trailing 'B' or 'iB')."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([kmgt]?)(i?b)?\s*", str(text).lower())
    if not m or float(m.group(1)) <= 0:
        raise ValueError(f"not a positive size: {text!r} (e.g. 2G, 512M, 4096)")
    return int(float(m.group(1)) * _UNITS[m.group(2)])


def step_bytes(manifest: dict, keys) -> int:
    """Bytes of one step of ``keys`` as stored, from the first shard's file shapes: [N, T, ...]
    keys count prod(...) x itemsize."""
    import numpy as np
    files = manifest["shards"][0]["files"] if manifest.get("shards") else {}
    return sum(math.prod(files[k]["shape"][2:]) * np.dtype(files[k]["dtype"]).itemsize
               for k in keys if len(files[k]["shape"]) >= 2)


class TensorPeak(TorchDispatchMode):
    """``with TensorPeak() as m: ...`` -> ``m.peak``: the most bytes that tensors made by torch
    ops inside the block held at once (a storage counts once, however many views; views and
    in-place results of tensors from outside the block count nothing). Kernels' own scratch
    memory is not seen: the RSS test in tests/eval/test_memory.py checks what that leaves out."""

    def __init__(self):
        super().__init__()
        self.live, self.peak, self.refs = 0, 0, {}

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        inputs = {t.untyped_storage().data_ptr() for t in tree_leaves((args, kwargs))
                  if isinstance(t, torch.Tensor)}
        for t in tree_leaves(out):
            if not isinstance(t, torch.Tensor):
                continue
            key, n = t.untyped_storage().data_ptr(), t.untyped_storage().nbytes()
            if key in self.refs:
                self.refs[key][0] += 1
            elif key in inputs or not n:
                continue
            else:
                self.refs[key] = [1, n]
                self.live += n
                self.peak = max(self.peak, self.live)
            weakref.finalize(t, self._drop, key)
        return out

    def _drop(self, key: int) -> None:
        ref = self.refs[key]
        ref[0] -= 1
        if ref[0] == 0:
            del self.refs[key]
            self.live -= ref[1]


@dataclass(frozen=True)
class Footprint:
    """What one trajectory costs, from the dataset and a probe of the model."""
    L: int  # steps per trajectory
    step_bytes: int  # stored bytes of one step of the keys read
    state_bytes: int  # recurrent state after the first step
    state_growth: int = 0  # its growth per further step (caches), 0 for a fixed-size state
    derived_bytes: int = 0  # bytes per step that prepare_inputs adds (latents of frames)
    encode_bytes: int = 0  # prepare_inputs' working memory per frame (0: it computes nothing)
    work_bytes: int = 0  # peak tensor bytes of one step and its errors, per trajectory
    n_metrics: int = 8  # metrics of a step's errors
    lookback: int = 1  # W: the longest restart (1: none)
    lookahead: int = 1  # k_max
    restart_stride: int = 10
    restarts: int = 0  # restart windows w evaluated (0: no horizon control)

    def state_at(self, t: int) -> int:
        return self.state_bytes + max(0, t - 1) * self.state_growth

    def window(self, chunk: int) -> int:
        return min(self.L, chunk + self.lookback - 1 + self.lookahead)

    def per_trajectory(self, chunk: int) -> int:
        """The bytes one more trajectory in the batch adds (the module docstring's B x terms)."""
        per_step = self.step_bytes + self.derived_bytes
        p = math.ceil(chunk / self.restart_stride) if self.restarts else 0
        restarts = p * (2 * self.state_at(self.lookback) + self.work_bytes + 3 * per_step)
        rows = (chunk + self.restarts * p) * self.n_metrics * ROW_BYTES
        return (self.window(chunk) * per_step + 3 * self.state_at(self.L) + self.work_bytes
                + restarts + rows)


@dataclass(frozen=True)
class Plan:
    batch_size: int  # trajectories per batch
    chunk: int  # stream steps per time chunk
    encode_batch: int  # frames per prepare_inputs call (0: the whole window at once)
    flush_rows: int  # result rows the writer buffers before writing them
    estimated_bytes: int  # the estimate of the live bytes of one batch and chunk
    max_bytes: int  # the budget it was fitted to


def plan(fp: Footprint, n_trajectories: int, batch_size: int, max_bytes: int) -> Plan:
    """The largest (B <= batch_size, C <= L - 1) that fits ``max_bytes``, shrinking C to
    MIN_CHUNK first, then B, then C (see the module docstring)."""
    from l2world.eval.evaluate import EvalError
    full, live = max(1, fp.L - 1), max_bytes // RESIDENT
    flush = min(MAX_FLUSH_ROWS, max(MIN_FLUSH_ROWS, live // 8 // FLUSH_ROW_BYTES))
    cap = max(1, min(ENCODE_BATCH, live // 4 // fp.encode_bytes)) if fp.encode_bytes else 0

    def encode(b: int, c: int) -> int:
        return min(cap, b * fp.window(c))

    def cost(b: int, c: int) -> int:
        return (b * fp.per_trajectory(c) + c * fp.n_metrics * STEP_BYTES
                + encode(b, c) * fp.encode_bytes + flush * FLUSH_ROW_BYTES)

    def longest(b: int, lo: int) -> int:  # the largest C in [lo, full] that fits, or lo - 1
        hi = full
        if cost(b, lo) > live:
            return lo - 1
        while lo < hi:
            mid = (lo + hi + 1) // 2
            lo, hi = (mid, hi) if cost(b, mid) <= live else (lo, mid - 1)
        return lo

    b = max(1, min(batch_size, n_trajectories))
    c_min = min(full, MIN_CHUNK)
    c = longest(b, c_min)
    while c < c_min and b > 1:
        b = max(1, min(b - 1, b * live // cost(b, c_min)))
        c = longest(b, c_min)
    if c < c_min:
        c = longest(1, 1)
    if c < 1:
        raise EvalError(f"evaluate --max-bytes {max_bytes}: below the {RESIDENT * cost(1, 1)} "
                        f"bytes that one step of one trajectory needs (eval.memory); give a "
                        f"larger budget")
    return Plan(b, c, encode(b, c), flush, cost(b, c), max_bytes)

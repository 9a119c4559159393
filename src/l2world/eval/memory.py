"""How much of an evaluation set ``evaluate`` holds at once (issue 21): trajectories per batch B
and steps per time chunk C under a byte budget, from the dataset's manifest (bytes per step of
every key read) and a probe of the model's recurrent state (bytes per trajectory, and its growth
per step for caches such as attention's).

The stream runs step by step with the state carried from chunk to chunk, so a chunk needs its C
steps, the W - 1 steps before it that the longest horizon-control restart w = W feeds, and the
k_max steps after it that a forked rollout reads. Per trajectory, the estimate counts (in bytes)

    window    2 x (C + W - 1 + k_max) x step bytes  (the rows read, and what ``prepare_inputs``
                                                     derives from them)
    results   C x RESULT_BYTES                      (the chunk's errors and result rows)
    state     3 x state bytes at step L             (state, next state, a fork's copy)
    work      WORK x float32 bytes of one step      (decoding, SSIM, ...)
    restarts  ceil(C / stride) x (2 x state at W + WORK x float32 step + 3 x step bytes)

and B x that must fit ``max_bytes``. C shrinks first (to MIN_CHUNK steps), then B (to 1), then
C again; below one step of one trajectory the evaluation is refused. Not counted: the model's
parameters and torch itself, the results writer's buffer (up to 2^20 rows, ~45 MB) and a
model's own fixed-size batches in ``prepare_inputs`` (l2world-image encodes 512 frames at a
time). Results do not depend on B or C beyond float rounding (tests/eval/test_memory.py).
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass

DEFAULT_FRACTION = 0.5  # default budget: this share of the available RAM ...
FALLBACK_BYTES = 2 << 30  # ... or 2 GiB where the available RAM cannot be read
RESULT_BYTES = 768  # per trajectory step: up to 8 metrics x (errors and one result row)
WORK = 16  # float32 copies of one step's observation while a step is scored
MIN_CHUNK = 128  # steps per chunk before the batch shrinks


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


def step_bytes(manifest: dict, keys) -> tuple[int, int]:
    """(bytes of one step of ``keys`` as stored, float32 bytes of one step of the largest of
    them) from the first shard's file shapes: [N, T, ...] keys count prod(...) x itemsize."""
    import numpy as np
    files = manifest["shards"][0]["files"] if manifest.get("shards") else {}
    stored, largest = 0, 0
    for k in keys:
        shape = files[k]["shape"]
        if len(shape) < 2:
            continue
        n = math.prod(shape[2:])
        stored += n * np.dtype(files[k]["dtype"]).itemsize
        largest = max(largest, n)
    return stored, 4 * largest


@dataclass(frozen=True)
class Footprint:
    """What one trajectory costs, from the dataset and a probe of the model."""
    L: int  # steps per trajectory
    step_bytes: int  # stored bytes of one step of the keys read
    float_step_bytes: int  # float32 bytes of one step's observation
    state_bytes: int  # recurrent state after the first step
    state_growth: int  # its growth per further step (caches), 0 for a fixed-size state
    lookback: int = 1  # W: the longest restart (1: none)
    lookahead: int = 1  # k_max
    restart_stride: int = 10

    def state_at(self, t: int) -> int:
        return self.state_bytes + max(0, t - 1) * self.state_growth

    def per_trajectory(self, chunk: int, restarts: bool) -> int:
        window = chunk + self.lookback - 1 + self.lookahead
        out = (2 * window * self.step_bytes + chunk * RESULT_BYTES
               + 3 * self.state_at(self.L) + WORK * self.float_step_bytes)
        if restarts:
            out += math.ceil(chunk / self.restart_stride) * (
                2 * self.state_at(self.lookback) + WORK * self.float_step_bytes
                + 3 * self.step_bytes)
        return out


@dataclass(frozen=True)
class Plan:
    batch_size: int  # trajectories per batch
    chunk: int  # stream steps per time chunk
    estimated_bytes: int  # the estimate of the buffers for one batch and chunk
    max_bytes: int  # the budget it was fitted to


def plan(fp: Footprint, n_trajectories: int, batch_size: int, max_bytes: int,
         restarts: bool = False) -> Plan:
    """The largest (B <= batch_size, C <= L - 1) that fits ``max_bytes``, shrinking C to
    MIN_CHUNK first, then B, then C (see the module docstring)."""
    from l2world.eval.evaluate import EvalError
    full = max(1, fp.L - 1)
    cost = lambda b, c: b * fp.per_trajectory(c, restarts)  # noqa: E731

    def longest(b: int, lo: int) -> int:  # the largest C in [lo, full] that fits, or lo - 1
        hi = full
        if cost(b, lo) > max_bytes:
            return lo - 1
        while lo < hi:
            mid = (lo + hi + 1) // 2
            lo, hi = (mid, hi) if cost(b, mid) <= max_bytes else (lo, mid - 1)
        return lo

    b = max(1, min(batch_size, n_trajectories))
    c_min = min(full, MIN_CHUNK)
    c = longest(b, c_min)
    if c < c_min:
        b = max(1, max_bytes // fp.per_trajectory(c_min, restarts))
        c = longest(b, 1)
    if c < 1:
        raise EvalError(f"evaluate max_bytes={max_bytes}: one step of one trajectory needs "
                        f"~{cost(1, 1)} bytes; give a larger budget (--max-bytes)")
    return Plan(b, c, cost(b, c), max_bytes)

"""The one training loop under every trainer: world models (``train.trainer``), the VAE
(``train.vae``) and the theory lab's sequence models (``theory.mode``).

A trainer builds its model and optimiser, restores them from its checkpoint and hands the
loop two functions: ``step_fn(step)`` does optimiser step ``step + 1`` and returns its
metrics row, ``save(path)`` writes a checkpoint (the trainer's state plus ``rng_states()``).
The loop owns the rest, the same for all: the metrics log (``metrics.jsonl``: rows of steps
after the checkpoint are dropped on resume, so every step is logged once), checkpoints every
``ckpt_every`` steps and at the end, snapshots every ``keep_every``, the stop (SIGINT/SIGTERM,
or ``on_step`` returning True: checkpoint, then ``Stopped``, a ``KeyboardInterrupt``; one asked
during the last step is none, the run is complete; under torchrun the flag is all-reduced
before each step, so that every rank stops after the same one), the progress bar. NaN/Inf
checks are ``check_finite``, called by each ``step_fn`` where its loss is known. A resume is exact when ``step_fn`` draws its randomness only from the generators the
checkpoint carries (torch CPU and CUDA, numpy's and python's global ones, and any
``numpy.random.Generator`` the trainer saves itself).
"""

from __future__ import annotations

import json
import math
import random
import signal
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from tqdm import tqdm

from l2world.atomic import atomic_write
from l2world.runs import RunError
from l2world.train.distributed import Context


class Stopped(KeyboardInterrupt):
    """The loop stopped on a signal (or ``on_step``) after checkpointing; rerun to resume."""


class StopFlag:
    """SIGINT/SIGTERM ask the loop to checkpoint and stop at the end of the current step."""

    def __init__(self):
        self.set = False
        self._old = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread
                pass
        return self

    def _handle(self, *_):
        self.set = True

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)


def rng_states(device: torch.device) -> dict:
    """The global RNG states a checkpoint carries for an exact resume: torch's CPU generator,
    on CUDA the training device's (masks and noise are drawn there: models/image.py, nwm.py),
    numpy's and python's. One device, not ``get_rng_state_all()``: a process trains on one
    device, and under torchrun rank 0 would save the other ranks' devices as its own process
    sees them (never drawn from)."""
    return {"torch_rng": torch.get_rng_state(),
            "cuda_rng": torch.cuda.get_rng_state(device) if device.type == "cuda" else None,
            "numpy_rng": np.random.get_state(), "python_rng": random.getstate()}


def restore_rng(ckpt: dict, device: torch.device) -> None:
    """Undo ``rng_states``; a CPU checkpoint resumed on CUDA keeps the seeded CUDA state, and
    a checkpoint from before numpy's and python's states were saved leaves them as they are."""
    torch.set_rng_state(ckpt["torch_rng"])
    if device.type == "cuda" and ckpt.get("cuda_rng") is not None:
        torch.cuda.set_rng_state(ckpt["cuda_rng"], device)
    if ckpt.get("numpy_rng") is not None:
        np.random.set_state(ckpt["numpy_rng"])
    if ckpt.get("python_rng") is not None:
        random.setstate(ckpt["python_rng"])


def save_atomic(obj, path: Path) -> None:
    """torch.save, atomically and fsynced (``atomic.atomic_write``)."""
    def write(tmp: Path):
        with open(tmp, "wb") as f:  # a file object: the archive's inner name is fixed
            torch.save(obj, f)
    atomic_write(path, write)


def check_finite(out: Path, step: int, loss: float, grad_norm=None, error=RunError,
                 hint: str = "") -> None:
    """A one-line ``error`` naming the step (1-based) where the loss or gradient norm is NaN/Inf."""
    norm = "" if grad_norm is None else f" / gradient norm {float(grad_norm)}"
    if not (math.isfinite(loss) and (grad_norm is None or math.isfinite(float(grad_norm)))):
        raise error(f"{out}: loss {loss}{norm} at step {step + 1} is not finite; the run stops "
                    f"(last checkpoint kept{hint})")


def truncate_log(path: Path, step: int) -> None:
    """Keep the metric rows up to ``step`` (a resumed run rewrites the ones after it)."""
    if not path.exists():
        return
    keep = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line)["step"] <= step:
                keep.append(line)
        except (json.JSONDecodeError, KeyError):
            break  # a torn last line from a kill
    path.write_text("".join(f"{line}\n" for line in keep))


def run_loop(step_fn: Callable[[int], dict], save: Callable[[Path], None], out: Path,
             step: int, total: int, *, resumed: bool, ckpt_every: int, keep_every: int = 0,
             ctx: Context | None = None, progress: bool = False, desc: str = "",
             postfix: str | None = None, on_step: Callable[[int], bool | None] | None = None,
             start_row: dict | None = None, log_name: str = "metrics.jsonl") -> int:
    """Steps ``step`` .. ``total`` of the run in ``out``; returns the last step done.

    Rows that ``step_fn`` returns non-empty are logged as ``{"step": step, **row}`` (rank 0
    only); ``postfix`` names the row key shown on the bar; ``start_row`` is logged before the
    first step of a fresh run (the VAE's step-0 evaluation). ``resumed``: ``step`` comes from a
    checkpoint (a fresh run's log is emptied)."""
    ctx = ctx or Context()
    out, log_path = Path(out), Path(out) / log_name
    if ctx.is_main:
        truncate_log(log_path, step if resumed else -1)
    bar = tqdm(total=total, initial=step, desc=desc, unit="step",
               disable=not (progress and ctx.is_main), dynamic_ncols=True)
    stopped = False
    with StopFlag() as stop, open(log_path, "a") if ctx.is_main else _Null() as log, bar:
        if start_row is not None and not resumed:
            log.write(json.dumps(start_row) + "\n")
        while step < total and not (stopped := ctx.any_rank(stop.set)):
            row = step_fn(step)
            step += 1
            bar.update(1)
            if ctx.is_main:
                if row:
                    log.write(json.dumps({"step": step, **row}) + "\n")
                    log.flush()
                    if postfix in row:
                        bar.set_postfix({postfix: f"{row[postfix]:.4g}"})
                if step % ckpt_every == 0 or step == total:
                    save(out / "ckpt.pt")
                if keep_every and step % keep_every == 0:
                    (out / "snapshots").mkdir(exist_ok=True)
                    save(out / "snapshots" / f"step-{step:07d}.pt")
            if on_step is not None and on_step(step):
                stop.set = True
        if stopped and ctx.is_main:
            save(out / "ckpt.pt")
    if stopped:
        raise Stopped(f"stopped at step {step}; checkpoint saved, rerun to resume")
    return step


class _Null:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None

    def write(self, _):
        pass

    def flush(self):
        pass

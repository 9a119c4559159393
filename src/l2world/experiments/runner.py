"""A small stage runner: a stage names its inputs (stages that come first), its outputs (each a
path and a check that it is complete there) and a function; ``run_stages`` skips every stage
whose outputs are complete, runs the others in declaration order as their inputs finish, ``jobs``
at a time in spawned processes (torch at ``threads`` threads each), and says in one line which
stage finished or failed. Nothing is parsed from logs: the runner knows which future is which
stage. A killed run resumes: the same stages again skip what is complete and redo the rest.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import signal
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from tqdm import tqdm

from l2world.errors import L2WorldError


class StageError(L2WorldError):
    """A stage that failed with the project's own error, or a stage list that cannot run."""


@dataclass(frozen=True)
class Output:
    """One artefact of a stage: where it is, and ``complete()``: whether it is whole there."""
    path: Path
    complete: Callable[[], bool]


@dataclass(frozen=True)
class Stage:
    name: str  # unique; names the stage in the log and in a failure's line
    fn: Callable  # module level when it runs in a worker process (it is pickled)
    args: tuple = ()
    kwargs: dict = field(default_factory=dict)
    inputs: tuple[str, ...] = ()  # stages declared before this one that must finish first
    outputs: tuple[Output, ...] = ()  # all complete: skipped (none: the stage always runs)
    here: bool = False  # run in this process (a stage with its own worker pool, the report)
    steps: tuple[Path, int] | None = None  # a training: (run dir, max steps) for the step bar

    def complete(self) -> bool:
        return bool(self.outputs) and all(o.complete() for o in self.outputs)


def _call(fn, args: tuple, kwargs: dict, threads: int | None):
    if threads:
        import torch
        torch.set_num_threads(threads)
    return fn(*args, **kwargs)


def _checked(stages: list[Stage]) -> None:
    seen = set()
    for s in stages:
        if s.name in seen:
            raise StageError(f"two stages named {s.name!r}")
        missing = [i for i in s.inputs if i not in seen]
        if missing:
            raise StageError(f"stage {s.name!r}: inputs {missing} are not declared before it")
        seen.add(s.name)


def _failed(s: Stage, e: Exception, log) -> Exception:
    """The one line that names the failed stage, logged at once; the project's errors become a
    StageError with that line (the CLI prints it, exit 2), anything else keeps its traceback."""
    what = str(e) if isinstance(e, L2WorldError) else f"{type(e).__name__}: {e}"
    line = f"stage {s.name!r} failed: {what}".splitlines()[0]
    log(line)
    return StageError(line) if isinstance(e, L2WorldError) else e


class _Queue:
    """Stages by state: pending (inputs not finished), ready (in declaration order), finished
    (ran or complete). Completeness is checked once, when a stage's inputs have finished."""

    def __init__(self, stages: list[Stage]):
        self.order = {s.name: i for i, s in enumerate(stages)}
        self.pending, self.ready, self.finished = list(stages), [], set()

    def promote(self) -> list[str]:
        """Move the stages whose inputs have finished on; returns the names of those skipped
        as complete."""
        kept, moved = [], True
        while moved:
            moved = [s for s in self.pending if set(s.inputs) <= self.finished]
            for s in moved:
                self.pending.remove(s)
                if s.complete():
                    self.finished.add(s.name)
                    kept.append(s.name)
                else:
                    self.ready.append(s)
        self.ready.sort(key=lambda s: self.order[s.name])
        return kept


def run_stages(stages, jobs: int = 1, log=print, progress: bool = True,
               threads: int | None = 1, poll_s: float = 15.0,
               stop_workers: bool = False) -> dict[str, object]:
    """Run what is not complete yet; returns {stage name: its return value} of those that ran.
    ``jobs`` > 1: the stages not marked ``here`` run in that many spawned processes, without
    their own progress bars (one bar here follows the trainings' logged steps); ``jobs`` = 1:
    all in this process, in order. ``threads``: torch threads of every stage not marked
    ``here`` (None: as they are). A failed stage stops the run: the running ones finish, the
    others do not start."""
    stages = list(stages)
    _checked(stages)
    q, running, values = _Queue(stages), {}, {}
    ctx = mp.get_context("spawn")
    pids = ctx.SimpleQueue() if stop_workers else None  # each worker's pid, to stop it
    pool = (ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_tell_pid if pids else None,
                                initargs=(pids,) if pids else ())
            if jobs > 1 and any(not s.here for s in stages) else None)
    bar = StepBar(progress and pool is not None)
    try:
        while True:
            kept = q.promote()
            if kept:
                log(f"complete, kept: {', '.join(kept)}")
            here = next((s for s in q.ready if s.here or pool is None), None)
            if here is not None:
                q.ready.remove(here)
                try:
                    values[here.name] = _call(here.fn, here.args, here.kwargs,
                                              None if here.here else threads)
                except Exception as e:
                    raise _failed(here, e, log)
                q.finished.add(here.name)
                log(f"{here.name}: done")
                continue
            while q.ready and len(running) < jobs:
                s = q.ready.pop(0)
                kwargs = {**s.kwargs, "progress": False} if "progress" in s.kwargs else s.kwargs
                running[pool.submit(_call, s.fn, s.args, kwargs, threads)] = s
                if s.steps:
                    bar.watch(*s.steps)
            if not running:
                if q.pending:  # cannot happen: every input is declared before its stage
                    raise StageError(f"stages {[s.name for s in q.pending]} cannot start")
                return values
            done, _ = wait(list(running), timeout=poll_s, return_when=FIRST_COMPLETED)
            bar.poll()
            for f in done:
                s = running.pop(f)
                try:
                    values[s.name] = f.result()
                except Exception as e:
                    raise _failed(s, e, log)
                q.finished.add(s.name)
                log(f"{s.name}: done")
    except BaseException:
        if pids is not None and pool is not None:
            _terminate(pids)
        raise
    finally:
        bar.close()
        if pool is not None:
            pool.shutdown(cancel_futures=True)


def _tell_pid(pids) -> None:
    """The pool's initializer: a worker puts its pid where the runner can stop it."""
    pids.put(os.getpid())


def _terminate(pids) -> None:
    """SIGTERM every worker that has told its pid (the executor has no public way to stop its
    workers before Python 3.14's terminate_workers); the pool then sees them gone."""
    while not pids.empty():
        try:
            os.kill(pids.get(), signal.SIGTERM)
        except ProcessLookupError:  # already ended
            pass


def last_step(run_dir: Path) -> int:
    """The last logged step of a training run (0 before its first log line)."""
    try:
        lines = (Path(run_dir) / "metrics.jsonl").read_text().splitlines()
        return int(json.loads(lines[-1])["step"]) if lines else 0
    except (OSError, ValueError, KeyError):  # not started, or a line being written
        return 0


class StepBar:
    """One bar over the logged steps of the trainings that run in worker processes (their own
    bars would overwrite each other), updated on ``poll()``."""

    def __init__(self, enabled: bool = True):
        self.enabled, self.watched, self.bar = enabled, {}, None

    def watch(self, run_dir: Path, max_steps: int) -> None:
        self.watched[Path(run_dir)] = int(max_steps)

    def poll(self) -> None:
        if not (self.enabled and self.watched):
            return
        if self.bar is None:
            self.bar = tqdm(total=sum(self.watched.values()), unit="step", dynamic_ncols=True,
                            desc=f"train {len(self.watched)} models side by side")
        self.bar.total = sum(self.watched.values())
        self.bar.n = sum(min(last_step(r), n) for r, n in self.watched.items())
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()

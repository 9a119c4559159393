"""Exclusive locks on the directories a long job writes (a run, a dataset being generated), so
that a second process on the same directory is refused at once instead of interleaving its
writes with the first (two trainers on one run once wrote 537 metric rows, 237 of them twice).

``fcntl.flock`` on the directory itself (no lock file to list, copy or hash among its
contents): the kernel drops the lock when its process dies, so a killed job never leaves a
stale lock behind. Within one process a held lock is reentrant (resuming in the same process,
as the tests and the demos do).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from pathlib import Path

from l2world.errors import L2WorldError

_HELD: dict[str, tuple[int, int]] = {}  # resolved dir -> (fd, holders in this process)


class LockedError(L2WorldError):
    """Another process holds the directory."""


def acquire(directory: Path, what: str) -> None:
    """Lock ``directory`` (created if missing) for this process, or raise LockedError."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    key = str(directory.resolve())
    if key in _HELD:
        fd, n = _HELD[key]
        _HELD[key] = (fd, n + 1)
        return
    fd = os.open(directory, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise LockedError(f"{directory}: another process is writing this {what} now; wait for "
                          "it to end or stop it") from None
    _HELD[key] = (fd, 1)


def release(directory: Path) -> None:
    key = str(Path(directory).resolve())
    if key not in _HELD:
        return
    fd, n = _HELD.pop(key)
    if n > 1:
        _HELD[key] = (fd, n - 1)
        return
    fcntl.flock(fd, fcntl.LOCK_UN)
    os.close(fd)


@contextlib.contextmanager
def locked(directory: Path, what: str):
    acquire(directory, what)
    try:
        yield
    finally:
        release(directory)


@contextlib.contextmanager
def new_dir_removed_on_error(directory: Path):
    """Remove ``directory`` again if it did not exist and the block fails while it is still
    empty: a refused job leaves nothing behind."""
    directory = Path(directory)
    existed = directory.exists()
    try:
        yield
    except BaseException:
        if not existed and directory.is_dir() and not any(directory.iterdir()):
            release(directory)
            directory.rmdir()
        raise

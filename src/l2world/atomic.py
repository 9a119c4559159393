"""Atomic, durable file writes: the one helper behind every checkpoint, config, manifest, model
and figure the package writes. A kill (or a power loss) leaves the old file or the new one,
never a torn one: write to a temporary name beside the target, fsync it, rename it over the
target, fsync the directory (so that the rename itself is on disk)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable


def replace_durably(tmp: Path, path: Path) -> None:
    """fsync the finished ``tmp``, rename it to ``path``, fsync their directory."""
    fd = os.open(tmp, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)
    fd = os.open(Path(path).parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    """``write(tmp)`` fills a temporary file beside ``path`` (same suffix, so writers that pick
    a format by extension keep it), which then replaces ``path`` durably. The temporary name
    holds the pid and a random tag: parts on several machines may write one shared directory."""
    path = Path(path)
    tmp = path.with_name(f"{path.name}.tmp{os.getpid()}.{os.urandom(4).hex()}{path.suffix}")
    try:
        write(tmp)
        replace_durably(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)

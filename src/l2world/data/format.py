"""The on-disk dataset format shared by every l2world dataset (schema: docs/datasets.md).

A dataset is a directory::

    DIR/
      dataset.json        the request (kind, name, seed, scale, ...); written first, used to
                          refuse writing a different dataset into DIR and to resume
      envs.json           the environment table (id, parameters) of every env in the set
      shard-00000/        one folder per shard: one .npy file per key, trajectories first
        obs.npy action.npy ... checksums.json
      manifest.json       written last, atomically: config, package version, counts, keys,
                          per-shard per-file sha256; its presence means the dataset is complete

Shards are written to a temporary folder and renamed into place, so a shard folder either is
complete or does not exist; a killed run leaves only ``*.tmp*`` folders, which are redone.
Readers memory-map the ``.npy`` files, so a training window never loads the whole set.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from l2world.errors import L2WorldError

FORMAT = "l2world-dataset"
SCHEMA_VERSION = 1


class DatasetError(L2WorldError):
    """A dataset on disk is missing, corrupt, of another kind, or not what was asked for."""


def shard_name(index: int) -> str:
    return f"shard-{index:05d}"


def sha256_file(path: Path, block: int = 1 << 22) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(block):
            h.update(chunk)
    return h.hexdigest()


def write_json_atomic(path: Path, obj) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=1, sort_keys=False)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def read_json(path: Path) -> dict:
    try:
        with open(path) as f:
            return json.load(f)
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing") from None
    except json.JSONDecodeError as e:
        raise DatasetError(f"{path}: not valid JSON ({e})") from None


def write_shard(root: Path, index: int, arrays: dict[str, np.ndarray]) -> dict:
    """Write one shard atomically; returns its manifest entry (files with shape, dtype, sha256)."""
    final = root / shard_name(index)
    tmp = root / f"{shard_name(index)}.tmp{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    files = {}
    n = None
    for key, arr in arrays.items():
        arr = np.ascontiguousarray(arr)
        if n is None:
            n = int(arr.shape[0])
        elif arr.shape[0] != n:
            raise ValueError(f"shard {index}: key {key!r} has {arr.shape[0]} rows, expected {n}")
        path = tmp / f"{key}.npy"
        np.save(path, arr, allow_pickle=False)
        files[key] = {"shape": list(arr.shape), "dtype": arr.dtype.str, "sha256": sha256_file(path)}
    entry = {"name": shard_name(index), "n_trajectories": n, "files": files}
    write_json_atomic(tmp / "checksums.json", entry)
    for f in tmp.iterdir():  # data must be on disk before the rename makes the shard visible
        fd = os.open(f, os.O_RDONLY)
        os.fsync(fd)
        os.close(fd)
    shutil.rmtree(final, ignore_errors=True)
    os.replace(tmp, final)
    return entry


def finished_shard(root: Path, index: int) -> dict | None:
    """The manifest entry of a shard that was completely written, else None."""
    path = root / shard_name(index) / "checksums.json"
    if not path.exists():
        return None
    try:
        return read_json(path)
    except DatasetError:
        return None


def remove_partial_shards(root: Path) -> int:
    """Delete temporary folders that a killed run left behind; returns how many."""
    n = 0
    for p in root.glob("shard-*.tmp*"):
        shutil.rmtree(p, ignore_errors=True)
        n += 1
    return n


def check_request(root: Path, request: dict) -> None:
    path = root / "dataset.json"
    if path.exists():
        old = read_json(path)
        if old != request:
            diff = sorted(k for k in set(old) | set(request) if old.get(k) != request.get(k))
            raise DatasetError(
                f"{root} holds a different dataset (differs in: {', '.join(diff)}: "
                f"{ {k: old.get(k) for k in diff} } vs { {k: request.get(k) for k in diff} }); "
                "choose another --out")
    elif root.exists() and any(root.iterdir()):
        raise DatasetError(f"{root} exists, is not empty and holds no l2world dataset; "
                           "choose another --out")


def begin_dataset(root: Path, request: dict) -> bool:
    """Open ``root`` for writing the dataset ``request`` describes (refusing anything else);
    returns True when that dataset is already complete there."""
    check_request(root, request)
    if (root / "manifest.json").exists():
        return True
    root.mkdir(parents=True, exist_ok=True)
    write_json_atomic(root / "dataset.json", request)
    remove_partial_shards(root)
    return False


@dataclass
class _Shard:
    name: str
    start: int  # global index of its first trajectory
    n: int
    arrays: dict  # key -> memory-mapped array


class ShardedDataset:
    """Read-only view of a complete dataset directory; arrays are memory-mapped.

    Trajectory ``i`` (global index) lives in the shard whose range holds it. ``verify=True``
    checks every file's sha256 against the manifest (and finiteness of float keys), naming the
    first bad file.
    """

    def __init__(self, root: str | Path, kind: str | None = None, verify: bool = True):
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(f"{self.root}: no such dataset directory")
        mpath = self.root / "manifest.json"
        if not mpath.exists():
            hint = " (generation not finished: run the same generate command to resume)" if (
                self.root / "dataset.json").exists() else ""
            raise DatasetError(f"{mpath}: missing, not a complete l2world dataset{hint}")
        self.manifest = read_json(mpath)
        if self.manifest.get("format") != FORMAT:
            raise DatasetError(f"{mpath}: not an l2world dataset manifest")
        if kind is not None and self.manifest.get("kind") != kind:
            raise DatasetError(
                f"{self.root}: holds a {self.manifest.get('kind')!r} dataset, expected {kind!r}")
        self.shards: list[_Shard] = []
        start = 0
        for entry in self.manifest["shards"]:
            arrays = {}
            for key, meta in entry["files"].items():
                path = self.root / entry["name"] / f"{key}.npy"
                if verify:
                    self._verify_file(path, meta)
                arrays[key] = self._open(path, meta)
            self.shards.append(_Shard(entry["name"], start, entry["n_trajectories"], arrays))
            start += entry["n_trajectories"]
        self.n_trajectories = start
        self._starts = np.array([s.start for s in self.shards], dtype=np.int64)

    @staticmethod
    def _verify_file(path: Path, meta: dict) -> None:
        if not path.exists():
            raise DatasetError(f"{path}: missing shard file")
        if sha256_file(path) != meta["sha256"]:
            raise DatasetError(f"{path}: checksum mismatch (corrupt or truncated shard file)")

    @staticmethod
    def _open(path: Path, meta: dict) -> np.ndarray:
        try:
            arr = np.load(path, mmap_mode="r", allow_pickle=False)
        except (ValueError, OSError, EOFError) as e:
            raise DatasetError(f"{path}: unreadable shard file ({e})") from None
        if list(arr.shape) != meta["shape"] or arr.dtype.str != meta["dtype"]:
            raise DatasetError(
                f"{path}: shape/dtype {arr.shape}/{arr.dtype.str} differ from the manifest's "
                f"{tuple(meta['shape'])}/{meta['dtype']}")
        if arr.dtype.kind == "f" and not np.isfinite(arr).all():
            raise DatasetError(f"{path}: contains NaN or infinite values")
        return arr

    @property
    def keys(self) -> list[str]:
        return list(self.shards[0].arrays) if self.shards else []

    def __len__(self) -> int:
        return self.n_trajectories

    def locate(self, i: int) -> tuple[_Shard, int]:
        if not 0 <= i < self.n_trajectories:
            raise IndexError(f"trajectory {i} out of range [0, {self.n_trajectories})")
        s = self.shards[int(np.searchsorted(self._starts, i, side="right")) - 1]
        return s, i - s.start

    def window(self, i: int, start: int = 0, length: int | None = None,
               keys: list[str] | None = None) -> dict[str, np.ndarray]:
        """Trajectory i, steps [start, start+length), as in-memory copies; reads only that slice."""
        shard, j = self.locate(i)
        out = {}
        for key in keys or self.keys:
            arr = shard.arrays[key]
            if arr.ndim >= 2:
                stop = arr.shape[1] if length is None else start + length
                out[key] = np.array(arr[j, start:stop])
            else:
                out[key] = np.array(arr[j])
        return out

    def column(self, key: str) -> np.ndarray:
        """One key for all trajectories, concatenated (loads it; meant for per-trajectory keys)."""
        return np.concatenate([np.asarray(s.arrays[key]) for s in self.shards])

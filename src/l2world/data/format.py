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
Readers memory-map the ``.npy`` files lazily, so opening a set touches no shard and a training
window never loads the whole set. ``l2world verify DIR`` (``data.verify``) checks every checksum.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from l2world.atomic import atomic_write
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
    atomic_write(path, lambda tmp: tmp.write_text(json.dumps(obj, indent=1) + "\n"))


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
        if not hasattr(arr, "write_into"):  # else stored by its own writer (data.frame_store)
            arr = np.ascontiguousarray(arr)
        if n is None:
            n = int(arr.shape[0])
        elif arr.shape[0] != n:
            raise ValueError(f"shard {index}: key {key!r} has {arr.shape[0]} rows, expected {n}")
        if hasattr(arr, "write_into"):
            files[key] = arr.write_into(tmp, key)
            continue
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


def remove_partial_shards(root: Path, indices=None) -> int:
    """Delete temporary folders that a killed run left behind (only those of shards in
    ``indices``, if given: other parts may be writing theirs); returns how many."""
    n = 0
    for p in root.glob("shard-*.tmp*"):
        if indices is not None and int(p.name[6:11]) not in indices:
            continue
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
    elif root.exists() and any(".tmp" not in p.name for p in root.iterdir()):
        # (a part starting beside another in one directory may see only its dataset.json.tmp*)
        raise DatasetError(f"{root} exists, is not empty and holds no l2world dataset; "
                           "choose another --out")


def begin_dataset(root: Path, request: dict, shards=None) -> bool:
    """Open ``root`` for writing the dataset ``request`` describes (refusing anything else);
    returns True when that dataset is already complete there. ``shards``: the indices this
    run writes (one part of the set, ``data.parts``), whose half-written folders alone are
    removed; default all."""
    check_request(root, request)
    if (root / "manifest.json").exists():
        return True
    root.mkdir(parents=True, exist_ok=True)
    write_json_atomic(root / "dataset.json", request)
    remove_partial_shards(root, shards)
    return False


def open_npy(path: Path, meta: dict) -> np.ndarray:
    """Memory-map one shard file after the checks that cost no read of its data.

    Checked here: the file exists and is an ``.npy`` file whose header (shape, dtype, C order)
    equals the manifest's ``meta`` and whose size is exactly header + data, so a truncated or
    extended file is refused. Not checked here: the content (sha256), which generation computes
    and ``l2world verify DIR`` checks, and finiteness, which readers check on the values they
    read (``window``, ``train.data.gather``) and ``verify`` on every value."""
    try:
        with open(path, "rb") as f:
            version = np.lib.format.read_magic(f)
            read = {(1, 0): np.lib.format.read_array_header_1_0,
                    (2, 0): np.lib.format.read_array_header_2_0}.get(version)
            if read is None:
                raise ValueError(f"unsupported .npy version {version}")
            shape, fortran, dtype = read(f)
            offset = f.tell()
            size = os.fstat(f.fileno()).st_size
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing shard file") from None
    except (ValueError, OSError, EOFError) as e:
        raise DatasetError(f"{path}: unreadable shard file ({e})") from None
    if list(shape) != meta["shape"] or dtype.str != meta["dtype"] or fortran:
        raise DatasetError(
            f"{path}: shape/dtype {shape}/{dtype.str} differ from the manifest's "
            f"{tuple(meta['shape'])}/{meta['dtype']}")
    nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if size != offset + nbytes:
        raise DatasetError(f"{path}: {size} bytes, expected {offset + nbytes} (truncated or "
                           "corrupt shard file)")
    if nbytes == 0:  # mmap cannot map zero bytes
        return np.empty(shape, dtype)
    return np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=tuple(shape))


def shard_file(folder: Path, key: str, meta: dict) -> Path:
    """The file of ``key`` in a shard folder: ``KEY.npy``, or what its entry names (a
    compressed store, ``data.frame_store``)."""
    return folder / meta.get("file", f"{key}.npy")


def open_shard_file(folder: Path, key: str, meta: dict):
    """The array of ``key`` in a shard folder: a memory map (``open_npy``), or for a
    compressed store a ``data.frame_store.ChunkedArray`` indexed the same way."""
    if "codec" in meta:
        from l2world.data.frame_store import open_stored
        return open_stored(shard_file(folder, key, meta), meta)
    return open_npy(shard_file(folder, key, meta), meta)


def require_finite(values: np.ndarray, path: Path) -> np.ndarray:
    """``values`` (read from ``path``) unchanged, or a DatasetError if a float is NaN or inf."""
    if values.dtype.kind == "f" and not np.isfinite(values).all():
        raise DatasetError(f"{path}: contains NaN or infinite values")
    return values


class _ShardArrays(Mapping):
    """key -> memory-mapped array of one shard; a file is mapped when its key is first read."""

    def __init__(self, ds: ShardedDataset, index: int):
        self._ds, self._index = ds, index

    def __getitem__(self, key: str) -> np.ndarray:
        return self._ds._array(self._index, key)

    def __iter__(self):
        return iter(self._ds.manifest["shards"][self._index]["files"])

    def __len__(self) -> int:
        return len(self._ds.manifest["shards"][self._index]["files"])


@dataclass
class _Shard:
    name: str
    start: int  # global index of its first trajectory
    n: int
    arrays: Mapping  # key -> memory-mapped array, mapped on first access


class ShardedDataset:
    """Read-only view of a complete dataset directory; arrays are memory-mapped lazily.

    Opening reads ``manifest.json`` only: no shard file is opened, hashed or mapped until a
    reader touches it, and then only the keys it reads (checked cheaply, see ``open_npy``). At
    most ``max_open_shards`` shards stay mapped (least recently used are dropped), so a set of
    32K shards stays far below Linux's default limit of 65,530 maps per process.
    Trajectory ``i`` (global index) lives in the shard whose range holds it. ``verify=True``
    runs the full check of ``l2world verify`` (sha256 and finiteness of every file) first.
    """

    def __init__(self, root: str | Path, kind: str | None = None, verify: bool = False,
                 max_open_shards: int = 256):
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
        if verify:
            from l2world.data.verify import verify_dataset
            verify_dataset(self.root, progress=False)
        self.max_open_shards = max(1, int(max_open_shards))
        self._open: OrderedDict[int, dict[str, np.ndarray]] = OrderedDict()
        self.shards: list[_Shard] = []
        start = 0
        for i, entry in enumerate(self.manifest["shards"]):
            self.shards.append(_Shard(entry["name"], start, entry["n_trajectories"],
                                      _ShardArrays(self, i)))
            start += entry["n_trajectories"]
        self.n_trajectories = start
        self._starts = np.array([s.start for s in self.shards], dtype=np.int64)

    def _array(self, index: int, key: str) -> np.ndarray:
        arrays = self._open.get(index)
        if arrays is None:
            while len(self._open) >= self.max_open_shards:
                self._open.popitem(last=False)  # unmapped once no caller holds its arrays
            arrays = self._open[index] = {}
        self._open.move_to_end(index)
        if key not in arrays:
            entry = self.manifest["shards"][index]
            if key not in entry["files"]:
                raise KeyError(f"{self.root / entry['name']}: no key {key!r}; "
                               f"keys: {', '.join(entry['files'])}")
            arrays[key] = open_shard_file(self.root / entry["name"], key, entry["files"][key])
        return arrays[key]

    def path(self, shard: _Shard, key: str) -> Path:
        index = int(np.searchsorted(self._starts, shard.start, side="right")) - 1
        return shard_file(self.root / shard.name, key,
                          self.manifest["shards"][index]["files"].get(key, {}))

    def __getstate__(self):  # picklable: maps are reopened on demand
        state = self.__dict__.copy()
        state["_open"] = OrderedDict()
        return state

    @property
    def keys(self) -> list[str]:
        return list(self.manifest["shards"][0]["files"]) if self.shards else []

    def __len__(self) -> int:
        return self.n_trajectories

    def locate(self, i: int) -> tuple[_Shard, int]:
        if not 0 <= i < self.n_trajectories:
            raise IndexError(f"trajectory {i} out of range [0, {self.n_trajectories})")
        s = self.shards[int(np.searchsorted(self._starts, i, side="right")) - 1]
        return s, i - s.start

    def window(self, i: int, start: int = 0, length: int | None = None,
               keys: list[str] | None = None) -> dict[str, np.ndarray]:
        """Trajectory i, steps [start, start+length), as in-memory copies; reads only that slice
        and checks that its floats are finite."""
        shard, j = self.locate(i)
        out = {}
        for key in keys or self.keys:
            arr = shard.arrays[key]
            if arr.ndim >= 2:
                stop = arr.shape[1] if length is None else start + length
                out[key] = np.array(arr[j, start:stop])
            else:
                out[key] = np.array(arr[j])
            require_finite(out[key], self.path(shard, key))
        return out

    def column(self, key: str) -> np.ndarray:
        """One key for all trajectories, concatenated (loads it; meant for per-trajectory keys).

        Each shard's part is copied, so no more than ``max_open_shards`` maps stay open."""
        return np.concatenate([np.array(s.arrays[key]) for s in self.shards])

"""Compressed frame stores: a shard key kept as zstd-compressed chunks along time
(``generate maze --frame-store zstd``; measurements and choice: docs/maze-datasets.md).

A stored key ``frames`` of shape [N, T, ...] becomes one file ``frames.l2fs`` in its shard::

    b"L2WFS1\\n"  uint32 header length  JSON header {shape, dtype, codec, chunk}
    uint64 offsets [N * ceil(T / chunk) + 1]   (from the start of the data)
    data: the compressed chunks, row-major: trajectory 0 chunk 0, chunk 1, ..., trajectory 1 ...

Chunk ``c`` of trajectory ``n`` holds steps [c * chunk, (c + 1) * chunk), compressed on its own,
so a training window [start, start + L) of one trajectory decompresses only the ceil(L / chunk)
+ 1 chunks at most that it touches. Readers get a ``ChunkedArray``: indexed like the memory map
of the raw ``.npy`` file (``a[n]``, ``a[n, t0:t1]``, ``a[n, t]``, ``a[n0:n1]``, ``np.asarray(a)``,
``a.reshape(N * T, ...)``), it decompresses only what is asked for.

What is hashed (manifest entry of the key): ``sha256``, the stored file's bytes, which
``l2world verify`` and ``join`` check like any shard file; and ``data_sha256``, the decoded
array's bytes in C order, the same bytes as the raw ``.npy`` file's data after its header, which
``verify`` checks by decoding every chunk. The stored bytes are a function of the frames, the
codec and level and the chunk length, and of the zstd library (``zstandard`` is pinned in
constraints.txt; one-threaded compression at a fixed level is deterministic).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from pathlib import Path

import numpy as np

from l2world.data.format import DatasetError, sha256_file

MAGIC = b"L2WFS1\n"
SUFFIX = ".l2fs"
STORES = ("raw", "zstd")
"""``--frame-store`` choices: raw (``.npy``, memory-mapped) or zstd chunks (this module)."""
DEFAULT_LEVEL = 3
DEFAULT_CHUNK = 16  # steps per chunk: docs/maze-datasets.md, Frame store (ratio vs random reads)


def parse_store(text: str | None) -> tuple[str, int] | None:
    """``"raw"``/None -> None; ``"zstd"`` -> ("zstd", DEFAULT_LEVEL); ``"zstd-9"`` -> ("zstd",
    9)."""
    if text in (None, "raw"):
        return None
    m = re.fullmatch(r"zstd(?:-(\d+))?", str(text))
    if not m or not 1 <= int(m.group(1) or DEFAULT_LEVEL) <= 22:
        raise DatasetError(f"--frame-store must be raw, zstd or zstd-LEVEL (1..22), got {text!r}")
    return "zstd", int(m.group(1) or DEFAULT_LEVEL)


def store_name(store: tuple[str, int] | None) -> str:
    return "raw" if store is None else f"{store[0]}-{store[1]}"


def _zstd():
    try:
        import zstandard
    except ImportError:  # a core dependency; only a broken install lands here
        raise DatasetError("the zstd frame store needs the 'zstandard' package "
                           "(pip install zstandard)") from None
    return zstandard


def encode_chunks(arr: np.ndarray, level: int = DEFAULT_LEVEL, chunk: int = DEFAULT_CHUNK
                  ) -> list[bytes]:
    """The compressed chunks of ``arr`` [N, T, ...] in file order (one thread)."""
    comp = _zstd().ZstdCompressor(level=level, threads=0)
    arr = np.ascontiguousarray(arr)
    return [comp.compress(arr[n, a:a + chunk].tobytes())
            for n in range(arr.shape[0]) for a in range(0, arr.shape[1], chunk)]


def _header(shape, dtype: np.dtype, level: int, chunk: int) -> dict:
    return {"shape": list(shape), "dtype": np.dtype(dtype).str, "codec": f"zstd-{level}",
            "chunk": int(chunk)}


class EncodedArray:
    """An array to be stored compressed: what ``data.format.write_shard`` writes through
    ``write_into`` instead of ``np.save`` (so any generator can hand one in)."""

    def __init__(self, arr: np.ndarray, level: int = DEFAULT_LEVEL, chunk: int = DEFAULT_CHUNK):
        if arr.ndim < 2:
            raise ValueError("a frame store holds per-step keys [N, T, ...]")
        self.arr, self.level, self.chunk = np.ascontiguousarray(arr), int(level), int(chunk)
        self.shape = self.arr.shape

    def write_into(self, folder: Path, key: str) -> dict:
        """Write ``folder/KEY.l2fs``; returns its manifest entry."""
        blobs = encode_chunks(self.arr, self.level, self.chunk)
        head = json.dumps(_header(self.shape, self.arr.dtype, self.level, self.chunk)).encode()
        offsets = np.zeros(len(blobs) + 1, "<u8")
        np.cumsum([len(b) for b in blobs], out=offsets[1:])
        path = folder / f"{key}{SUFFIX}"
        with open(path, "wb") as f:
            f.write(MAGIC + np.uint32(len(head)).tobytes() + head + offsets.tobytes())
            for b in blobs:
                f.write(b)
        return {**_header(self.shape, self.arr.dtype, self.level, self.chunk),
                "file": path.name, "sha256": sha256_file(path),
                "data_sha256": hashlib.sha256(memoryview(self.arr).cast("B")).hexdigest()}


def is_stored(meta: dict) -> bool:
    """Whether a manifest file entry is a compressed store (else a raw ``.npy`` file)."""
    return "codec" in meta


class ChunkedArray:
    """Read-only view of a ``.l2fs`` file, indexed like the raw memory map (module docstring).

    Opening reads the header and offsets only and checks them against the manifest's ``meta``
    and the file size (so a truncated file is refused); chunks are decompressed on demand, the
    last one decoded kept for the next read."""

    def __init__(self, path: Path, meta: dict):
        self.path = Path(path)
        try:
            with open(self.path, "rb") as f:
                if f.read(len(MAGIC)) != MAGIC:
                    raise ValueError("not an l2world frame store file")
                n = int(np.frombuffer(f.read(4), "<u4")[0])
                head = json.loads(f.read(n))
                self.shape = tuple(head["shape"])
                self.chunk = int(head["chunk"])
                per_row = -(-self.shape[1] // self.chunk)
                self.offsets = np.frombuffer(f.read(8 * (self.shape[0] * per_row + 1)), "<u8")
                self._data_start = f.tell()
                size = os.fstat(f.fileno()).st_size
        except FileNotFoundError:
            raise DatasetError(f"{self.path}: missing shard file") from None
        except (ValueError, OSError, KeyError, IndexError, json.JSONDecodeError) as e:
            raise DatasetError(f"{self.path}: unreadable frame store file ({e})") from None
        if {k: head.get(k) for k in ("shape", "dtype", "codec", "chunk")} != {
                k: meta.get(k) for k in ("shape", "dtype", "codec", "chunk")}:
            raise DatasetError(f"{self.path}: header {head} differs from the manifest's entry")
        end = self._data_start + int(self.offsets[-1]) if len(self.offsets) else -1
        if len(self.offsets) != self.shape[0] * per_row + 1 or size != end:
            raise DatasetError(f"{self.path}: {size} bytes, expected {end} (truncated or "
                               "corrupt shard file)")
        self.dtype = np.dtype(head["dtype"])
        self.ndim = len(self.shape)
        self._per_row = per_row
        self._mm = None
        self._last: tuple[int, np.ndarray] | None = None
        self._dec = None

    def __getstate__(self):
        return {**self.__dict__, "_mm": None, "_last": None, "_dec": None}

    def __len__(self) -> int:
        return self.shape[0]

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    @property
    def nbytes(self) -> int:
        return self.size * self.dtype.itemsize

    def chunk_data(self, k: int) -> np.ndarray:
        """Chunk ``k`` (file order) decoded: [steps, ...]."""
        if self._last is not None and self._last[0] == k:
            return self._last[1]
        if self._mm is None:
            self._mm = np.memmap(self.path, np.uint8, mode="r")
            self._dec = _zstd().ZstdDecompressor()
        a, b = self._data_start + int(self.offsets[k]), self._data_start + int(self.offsets[k + 1])
        steps = min(self.chunk, self.shape[1] - (k % self._per_row) * self.chunk)
        try:
            raw = self._dec.decompress(self._mm[a:b])
            out = np.frombuffer(raw, self.dtype).reshape(steps, *self.shape[2:])
        except Exception as e:  # zstd errors, or a chunk of the wrong size
            raise DatasetError(f"{self.path}: chunk {k} does not decode ({e})") from None
        self._last = (k, out)
        return out

    def steps(self, n: int, t0: int, t1: int) -> np.ndarray:
        """Trajectory ``n``, steps [t0, t1) (0 <= t0 <= t1 <= T), as a new array."""
        out = np.empty((max(0, t1 - t0), *self.shape[2:]), self.dtype)
        for c in range(t0 // self.chunk, -(-t1 // self.chunk)):  # one copy out of each chunk
            a, b = max(t0, c * self.chunk), min(t1, (c + 1) * self.chunk)
            out[a - t0:b - t0] = self.chunk_data(n * self._per_row + c)[a - c * self.chunk:
                                                                        b - c * self.chunk]
        return out

    def __getitem__(self, key):
        key = key if isinstance(key, tuple) else (key,)
        rows, rest = key[0], key[1:]
        if isinstance(rows, (int, np.integer)):
            n = range(self.shape[0])[rows]
            if not rest:
                return self.steps(n, 0, self.shape[1])
            t, more = rest[0], rest[1:]
            if isinstance(t, (int, np.integer)):
                t = range(self.shape[1])[t]
                return self.steps(n, t, t + 1)[(0, *more)]
            if isinstance(t, slice) and t.step in (None, 1):
                r = range(self.shape[1])[t]
                got = self.steps(n, r.start, max(r.start, r.stop))
                return got[(slice(None), *more)] if more else got
            return self.steps(n, 0, self.shape[1])[(t, *more)]
        if isinstance(rows, slice):
            got = np.stack([self[n] for n in range(self.shape[0])[rows]]) if len(
                range(self.shape[0])[rows]) else np.empty((0, *self.shape[1:]), self.dtype)
            return got[(slice(None), *rest)] if rest else got
        return np.asarray(self)[key]

    def __array__(self, dtype=None, copy=None):
        out = self[:]
        return out if dtype is None else out.astype(dtype)

    def reshape(self, *shape):
        """``reshape(N * T, ...)``: a view indexed by flat step (what ``encode`` walks);
        any other shape decodes everything."""
        shape = tuple(shape[0]) if len(shape) == 1 and isinstance(shape[0], tuple) else shape
        if tuple(shape) == (self.shape[0] * self.shape[1], *self.shape[2:]):
            return _FlatSteps(self)
        return np.asarray(self).reshape(shape)

    def decode_all_sha256(self) -> str:
        """sha256 of the decoded array's bytes, chunk by chunk (bounded memory)."""
        h = hashlib.sha256()
        for k in range(len(self.offsets) - 1):
            h.update(memoryview(np.ascontiguousarray(self.chunk_data(k))).cast("B"))
        return h.hexdigest()


class _FlatSteps:
    """[N * T, ...] view of a ChunkedArray: contiguous slices of flat steps."""

    def __init__(self, arr: ChunkedArray):
        self.arr = arr
        self.shape = (arr.shape[0] * arr.shape[1], *arr.shape[2:])
        self.dtype, self.ndim = arr.dtype, len(self.shape)

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, key):
        if not isinstance(key, slice):
            raise TypeError("a flat view of a frame store takes contiguous slices only")
        r = range(self.shape[0])[key]
        if r.step != 1:
            raise TypeError("a flat view of a frame store takes contiguous slices only")
        T, parts, i = self.arr.shape[1], [], r.start
        while i < r.stop:
            n, t = divmod(i, T)
            stop = min(r.stop, (n + 1) * T)
            parts.append(self.arr.steps(n, t, t + stop - i))
            i = stop
        return np.concatenate(parts) if parts else np.empty((0, *self.shape[1:]), self.dtype)

    def __array__(self, dtype=None, copy=None):
        out = self[:]
        return out if dtype is None else out.astype(dtype)


def open_stored(path: Path, meta: dict) -> ChunkedArray:
    return ChunkedArray(path, meta)


def verify_stored(path: Path, meta: dict) -> None:
    """The full check of one stored file: its sha256, then every chunk decoded and the decoded
    bytes' sha256 (``data_sha256``)."""
    arr = ChunkedArray(path, meta)
    if sha256_file(path) != meta["sha256"]:
        raise DatasetError(f"{path}: checksum mismatch (corrupt or truncated shard file)")
    if arr.decode_all_sha256() != meta["data_sha256"]:
        raise DatasetError(f"{path}: decoded frames' checksum mismatch (data_sha256)")


def encode_keys(arrays: dict, store: tuple[str, int] | None, keys=("frames",),
                chunk: int = DEFAULT_CHUNK) -> dict:
    """``arrays`` with ``keys`` wrapped for compressed storage (unchanged for the raw store)."""
    if store is None:
        return arrays
    return {k: EncodedArray(v, store[1], chunk) if k in keys else v for k, v in arrays.items()}

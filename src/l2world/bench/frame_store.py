"""``l2world bench frame-store --dataset DIR``: candidate frame codecs measured on a real frame
set (ratio, encode and decode frames/s on one thread), and the chosen store's reads the way the
loaders make them (docs/maze-datasets.md#frame-store).

Throughput is frames per CPU-second of this process (``time.process_time``) as well as per
wall-clock second: on a shared machine the wall figure measures the other jobs too.
"""

from __future__ import annotations

import io
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from l2world.data.format import ShardedDataset
from l2world.data.frame_store import ChunkedArray, EncodedArray, is_stored

Codec = tuple[Callable[[np.ndarray], list[bytes]], Callable[[list[bytes], tuple], np.ndarray]]


def _zstd(level: int) -> Codec:
    import zstandard
    comp, dec = zstandard.ZstdCompressor(level=level), zstandard.ZstdDecompressor()
    return (lambda x: [comp.compress(x.tobytes())],
            lambda b, shape: np.frombuffer(dec.decompress(b[0]), np.uint8).reshape(shape))


def _blosc2(codec: str, filt: str, typesize: int, clevel: int) -> Codec:
    import blosc2
    blosc2.set_nthreads(1)
    params = {"codec": blosc2.Codec[codec], "clevel": clevel, "filters": [blosc2.Filter[filt]],
              "typesize": typesize, "nthreads": 1}
    return (lambda x: [blosc2.compress2(x.tobytes(), **params)],
            lambda b, shape: np.frombuffer(blosc2.decompress2(b[0]), np.uint8).reshape(shape))


def _image(fmt: str, **save) -> Codec:
    """One image file per frame (PNG / lossless WebP): what a tar shard of WebDataset holds."""
    from PIL import Image

    def enc(x):
        out = []
        for f in x:
            b = io.BytesIO()
            Image.fromarray(f).save(b, format=fmt, **save)
            out.append(b.getvalue())
        return out
    return enc, lambda bs, shape: np.stack([np.asarray(Image.open(io.BytesIO(b)).convert("RGB"))
                                            for b in bs]).reshape(shape)


def candidates() -> dict[str, tuple[Callable[[], Codec], int]]:
    """name -> (codec factory, frames per chunk); those whose package is missing are skipped."""
    out: dict[str, tuple[Callable[[], Codec], int]] = {}
    for level in (1, 3, 9, 15):
        for chunk in (1, 16, 64):
            out[f"zstd-{level} chunk {chunk}"] = (lambda lv=level: _zstd(lv), chunk)
    try:
        import blosc2  # noqa: F401
        for codec in ("ZSTD", "LZ4"):
            for filt, ts in (("NOFILTER", 1), ("SHUFFLE", 3), ("BITSHUFFLE", 1)):
                for clevel in (5, 9):
                    out[f"blosc2-{codec.lower()}-{filt.lower()}-ts{ts}-c{clevel} chunk 16"] = (
                        lambda c=codec, f=filt, t=ts, cl=clevel: _blosc2(c, f, t, cl), 16)
    except ImportError:
        pass
    out["png-1 per frame"] = (lambda: _image("PNG", compress_level=1), 1)
    out["png-6 per frame"] = (lambda: _image("PNG", compress_level=6), 1)
    out["webp-lossless-m0 per frame"] = (
        lambda: _image("WEBP", lossless=True, method=0, quality=0), 1)
    out["webp-lossless-m4 per frame"] = (
        lambda: _image("WEBP", lossless=True, method=4, quality=100), 1)
    return out


def _clock() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def _rates(n: int, t0: tuple[float, float]) -> dict:
    wall, cpu = time.perf_counter() - t0[0], time.process_time() - t0[1]
    return {"frames_per_cpu_s": round(n / max(cpu, 1e-9)), "frames_per_wall_s": round(
        n / max(wall, 1e-9))}


def measure_codec(frames: np.ndarray, codec: Codec, chunk: int) -> dict:
    """Ratio and throughputs of one codec on frames [n, H, W, 3], exact round trip checked."""
    enc, dec = codec
    chunks = [frames[a:a + chunk] for a in range(0, len(frames), chunk)]
    t0 = _clock()
    blobs = [enc(c) for c in chunks]
    encode = _rates(len(frames), t0)
    t0 = _clock()
    back = [dec(b, c.shape) for b, c in zip(blobs, chunks)]
    decode = _rates(len(frames), t0)
    exact = all(np.array_equal(a, b) for a, b in zip(back, chunks))
    size = sum(len(x) for b in blobs for x in b)
    return {"ratio": round(frames.nbytes / size, 3), "bytes_per_frame": round(size / len(frames)),
            "encode": encode, "decode": decode, "exact": exact}


def sample_frames(ds: ShardedDataset, n: int, key: str = "frames") -> np.ndarray:
    """The first ``n`` frames of the set, trajectory after trajectory: [n, H, W, 3]."""
    out, total = [], 0
    for i in range(len(ds)):
        w = ds.window(i, keys=[key])[key]
        out.append(w[:n - total])
        total += len(out[-1])
        if total >= n:
            break
    return np.concatenate(out)


def measure_reads(arr, n_reads: int, window: int, seed: int = 0) -> dict:
    """Random reads from a shard's frames array (raw memory map or ChunkedArray): windows of
    ``window`` steps at random (trajectory, start), and single random frames (stage 1's VAE
    sampling, ``train.vae.FrameSource``)."""
    rng = np.random.default_rng(seed)
    n, T = arr.shape[:2]
    rows, starts = rng.integers(0, n, n_reads), rng.integers(0, max(1, T - window + 1), n_reads)
    t0 = _clock()
    for r, s in zip(rows, starts):  # np.array: a copy, so a memory map's pages are read
        np.array(arr[int(r), int(s):int(s) + window])
    windows = _rates(n_reads * min(window, T), t0)
    rows, ts = rng.integers(0, n, n_reads), rng.integers(0, T, n_reads)
    t0 = _clock()
    for r, t in zip(rows, ts):
        np.array(arr[int(r), int(t)])
    return {"window": window, "windows": windows, "single_frames": _rates(n_reads, t0)}


def bench_frame_store(dataset: str, frames: int = 1000, names: list[str] | None = None,
                      store_level: int = 3, store_chunk: int = 16, reads: int = 200,
                      window: int = 64) -> dict:
    """Every candidate on the first ``frames`` frames of ``dataset``; then the store as
    generation writes it (``EncodedArray``: level, chunk) on the set's first shard, against
    the raw memory map, read as the loaders read."""
    ds = ShardedDataset(dataset)
    sample = sample_frames(ds, frames)
    table = {}
    for name, (factory, chunk) in candidates().items():
        if names and not any(n in name for n in names):
            continue
        table[name] = measure_codec(sample, factory(), chunk)
    shard = ds.manifest["shards"][0]
    first = ds.shards[0].arrays["frames"]
    raw = np.asarray(first) if is_stored(shard["files"]["frames"]) else first
    with tempfile.TemporaryDirectory(prefix="l2world-fs-") as tmp:
        t0 = _clock()
        meta = EncodedArray(np.asarray(raw), store_level, store_chunk).write_into(Path(tmp),
                                                                                  "frames")
        encode = _rates(int(np.prod(raw.shape[:2])), t0)
        stored = ChunkedArray(Path(tmp) / meta["file"], meta)
        size = os.path.getsize(Path(tmp) / meta["file"])
        store = {"codec": meta["codec"], "chunk": store_chunk, "shard": shard["name"],
                 "frames": int(np.prod(raw.shape[:2])), "ratio": round(raw.nbytes / size, 3),
                 "encode_with_sha256": encode,
                 "reads": measure_reads(stored, reads, window),
                 "raw_reads": measure_reads(raw, reads, window)}
    return {"dataset": str(dataset), "resolution": int(sample.shape[1]),
            "sample_frames": len(sample), "candidates": table, "store": store,
            "load_average": list(os.getloadavg())}

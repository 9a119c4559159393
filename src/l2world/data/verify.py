"""``l2world verify DIR``: the full check of a dataset that opening it skips.

Opening a set (``ShardedDataset``) reads only its manifest and checks each file's header and
size when a reader first touches it. This reads every byte: for every shard file of the
manifest, its presence, header and size (``open_npy``), its sha256 against the manifest, and
that float keys hold no NaN or infinity; a compressed frame store (``data.frame_store``) also
has every chunk decoded and the decoded bytes checked against their sha256. The first bad file
is named in a ``DatasetError``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from tqdm import tqdm

from l2world.data.format import (DatasetError, ShardedDataset, open_npy, require_finite,
                                 sha256_file, shard_file)
from l2world.data.frame_store import is_stored, verify_stored

ROWS_PER_CHECK = 64  # trajectories read at once by the finiteness check: bounded memory


def _check_finite(path: Path, arr: np.ndarray) -> None:
    if arr.dtype.kind == "f":
        for a in range(0, max(len(arr), 1), ROWS_PER_CHECK):
            require_finite(arr[a:a + ROWS_PER_CHECK], path)


def verify_dataset(root: str | Path, progress: bool = True) -> dict:
    """Check every shard file of the dataset at ``root``; returns counts of what was checked.

    Raises ``DatasetError`` naming the first missing, truncated, corrupt or non-finite file."""
    ds = ShardedDataset(root)
    entries = ds.manifest["shards"]
    files = [(shard_file(ds.root / e["name"], k, meta), meta) for e in entries
             for k, meta in e["files"].items()]
    total = 0
    bar = tqdm(total=len(files), unit="file", desc=f"verify {ds.root.name}",
               disable=not progress, dynamic_ncols=True)
    with bar:
        for path, meta in files:
            if is_stored(meta):  # compressed: file sha256, then every chunk decoded and hashed
                verify_stored(path, meta)
                total += path.stat().st_size
                bar.update(1)
                continue
            arr = open_npy(path, meta)
            if sha256_file(path) != meta["sha256"]:
                raise DatasetError(f"{path}: checksum mismatch (corrupt or truncated shard file)")
            _check_finite(path, arr)
            total += path.stat().st_size
            del arr
            bar.update(1)
    return {"dataset": str(ds.root), "shards": len(entries), "files": len(files),
            "bytes": total, "trajectories": len(ds)}


def _verify(a) -> None:
    r = verify_dataset(a.dir, progress=not a.no_progress)
    print(f"ok: {r['dataset']}: {r['shards']} shards, {r['files']} files, "
          f"{r['bytes'] / 1e6:.1f} MB, {r['trajectories']} trajectories; checksums and "
          "finiteness verified")


def add_parser(sub) -> None:
    """The ``verify`` subcommand of ``l2world``."""
    v = sub.add_parser("verify", help="check every checksum and value of a dataset")
    v.add_argument("dir", metavar="DIR", help="dataset directory")
    v.add_argument("--no-progress", action="store_true", help="no progress bar")
    v.set_defaults(func=_verify)

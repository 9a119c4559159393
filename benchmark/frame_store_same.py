"""Check that a set generated with ``--frame-store zstd`` holds the raw set's frames bit for bit.

    python benchmark/frame_store_same.py RAW_DIR ZSTD_DIR

Both sets from the same request but the store. For every shard: the compressed store's
``data_sha256`` (the decoded frames' bytes) equals the sha256 of the raw ``frames.npy`` data,
and every other key's manifest entry (shape, dtype, sha256) is the same. Run on the 100K-frame
sets of docs/maze-datasets.md, "Frame store" (64 and 128 px, 13 shards each).
"""

import hashlib
import json
import sys
from pathlib import Path

import numpy as np


def main(raw: Path, comp: Path) -> None:
    shards = json.loads((comp / "manifest.json").read_text())["shards"]
    for e in shards:
        frames = np.load(raw / e["name"] / "frames.npy", mmap_mode="r")
        digest = hashlib.sha256(memoryview(np.ascontiguousarray(frames)).cast("B")).hexdigest()
        assert digest == e["files"]["frames"]["data_sha256"], e["name"]
        other = json.loads((raw / e["name"] / "checksums.json").read_text())["files"]
        assert {k: v for k, v in other.items() if k != "frames"} == {
            k: v for k, v in e["files"].items() if k != "frames"}, e["name"]
    print(f"{comp}: decoded frames == {raw}'s in {len(shards)} shards; other keys identical")


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]))

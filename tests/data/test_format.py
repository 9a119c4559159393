"""The reader's contract: opening is lazy (no file opened, hashed or mapped), a shard is mapped
and cheaply checked when first touched, and ``verify`` finds what the cheap check cannot."""

import io
import json
import os
from pathlib import Path

import numpy as np
import pytest

from l2world.cli import main
from l2world.data.format import FORMAT, DatasetError, ShardedDataset, sha256_file, shard_name
from l2world.data.verify import verify_dataset

N_SHARDS = 20_000


def _maps(root: Path) -> int:
    """Memory maps of this process onto files under ``root``."""
    with open("/proc/self/maps") as f:
        return sum(str(root) in line for line in f)


def _tiny_set(root: Path, n_shards: int) -> Path:
    """A dataset of ``n_shards`` shards, each one trajectory of 2 steps of key ``x`` (float32)
    holding its shard index; written directly (no generator) so 20,000 shards take ~2 s."""
    root.mkdir()
    buf = io.BytesIO()
    np.save(buf, np.zeros((1, 2), np.float32))
    header = buf.getvalue()[:-8]  # the data is the last 8 bytes
    shards = []
    for k in range(n_shards):
        d = root / shard_name(k)
        d.mkdir()
        (d / "x.npy").write_bytes(header + np.full(2, k, np.float32).tobytes())
        shards.append({"name": shard_name(k), "n_trajectories": 1, "files": {"x": {
            "shape": [1, 2], "dtype": "<f4", "sha256": ""}}})
    for s in shards[:3]:  # the few shards the verify test reads get real checksums
        s["files"]["x"]["sha256"] = sha256_file(root / s["name"] / "x.npy")
    (root / "manifest.json").write_text(json.dumps(
        {"format": FORMAT, "kind": "test", "shards": shards}))
    return root


@pytest.fixture(scope="module")
def many(tmp_path_factory):
    return _tiny_set(tmp_path_factory.mktemp("many") / "d", N_SHARDS)


@pytest.mark.slow
@pytest.mark.skipif(not os.path.exists("/proc/self/maps"), reason="needs /proc (Linux)")
def test_opening_20k_shards_maps_nothing_until_read(many):
    before = _maps(many)
    ds = ShardedDataset(many)
    assert len(ds) == N_SHARDS and ds.keys == ["x"]
    assert _maps(many) == before == 0
    w = ds.window(12_345)
    assert w["x"].tolist() == [12_345.0, 12_345.0]
    assert _maps(many) == 1  # only the shard that was read


@pytest.mark.slow
@pytest.mark.skipif(not os.path.exists("/proc/self/maps"), reason="needs /proc (Linux)")
def test_open_maps_stay_bounded(many):
    import gc
    gc.collect()  # datasets of earlier tests on the same files may still hold maps
    before = _maps(many)
    ds = ShardedDataset(many, max_open_shards=8)
    for i in range(0, 400, 7):
        assert ds.window(i)["x"][0] == i
    gc.collect()
    assert _maps(many) - before <= 8


def test_column_copies_so_no_maps_stay_open(tmp_path):
    root = _tiny_set(tmp_path / "d", 40)
    ds = ShardedDataset(root, max_open_shards=4)
    col = ds.column("x")
    assert col.shape == (40, 2) and col[:, 0].tolist() == list(range(40)) and _maps(root) <= 4


def _small(tmp_path, n=3) -> Path:
    return _tiny_set(tmp_path / "small", n)


def test_first_touch_refuses_a_truncated_or_mismatched_file(tmp_path):
    root = _small(tmp_path)
    f = root / shard_name(1) / "x.npy"
    f.write_bytes(f.read_bytes()[:-3])
    ds = ShardedDataset(root)  # nothing is read at open
    assert ds.window(0)["x"][0] == 0
    with pytest.raises(DatasetError, match=r"shard-00001/x.npy: \d+ bytes, expected"):
        ds.window(1)
    np.save(f, np.zeros((1, 3), np.float32))  # a complete file of another shape
    with pytest.raises(DatasetError, match="shard-00001/x.npy: shape/dtype"):
        ShardedDataset(root).window(1)
    (f).unlink()
    with pytest.raises(DatasetError, match="shard-00001/x.npy: missing"):
        ShardedDataset(root).window(1)


def test_verify_names_the_first_bad_file(tmp_path, capsys):
    root = _small(tmp_path)
    assert verify_dataset(root, progress=False)["files"] == 3
    assert main(["verify", str(root), "--no-progress"]) == 0
    f = root / shard_name(2) / "x.npy"
    data = bytearray(f.read_bytes())
    data[-1] ^= 0xFF  # same size and header: only the checksum can tell
    f.write_bytes(bytes(data))
    ShardedDataset(root).window(2)  # the cheap first-touch check passes
    with pytest.raises(DatasetError, match="shard-00002/x.npy: checksum mismatch"):
        verify_dataset(root, progress=False)
    with pytest.raises(DatasetError, match="shard-00002/x.npy: checksum mismatch"):
        ShardedDataset(root, verify=True)
    capsys.readouterr()
    assert main(["verify", str(root), "--no-progress"]) == 2
    assert "shard-00002/x.npy: checksum mismatch" in capsys.readouterr().err


def test_verify_checks_finiteness(tmp_path):
    root = _small(tmp_path)
    f = root / shard_name(0) / "x.npy"
    np.save(f, np.array([[np.nan, 0]], np.float32))
    m = json.loads((root / "manifest.json").read_text())
    m["shards"][0]["files"]["x"]["sha256"] = sha256_file(f)  # consistent, yet not finite
    (root / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(DatasetError, match="shard-00000/x.npy: contains NaN"):
        verify_dataset(root, progress=False)


def test_dataset_pickles_without_its_maps(tmp_path):
    import pickle
    ds = ShardedDataset(_small(tmp_path))
    ds.window(1)
    other = pickle.loads(pickle.dumps(ds))
    assert other._open == {} and other.window(2)["x"][0] == 2

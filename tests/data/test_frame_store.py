"""The zstd frame store (``data.frame_store``, ``generate maze --frame-store zstd``): exact
round trip, random reads equal the raw set's, verify and join check the stored form, and a
compressed set trains and evaluates as the raw one does."""

import hashlib
import json

import numpy as np
import pytest

from l2world.cli import main
from l2world.data.format import DatasetError, ShardedDataset
from l2world.data.frame_store import ChunkedArray, EncodedArray, parse_store
from l2world.data.maze import generate_maze
from l2world.data.parts import join_parts
from l2world.data.verify import verify_dataset
from l2world.data.batches import gather

# cpu-few-s at this scale: 4 trajectories x 100 steps at 32 px, two per shard: 2 shards
TINY = {"scale": 0.004, "progress": False, "shard_frames": 200}


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    root = tmp_path_factory.mktemp("fs")
    return (generate_maze("cpu-few-s", root / "raw", **TINY),
            generate_maze("cpu-few-s", root / "zstd", frame_store="zstd", **TINY))


def _stored(tmp_path, arr, chunk):
    meta = EncodedArray(arr, 3, chunk).write_into(tmp_path, "frames")
    return ChunkedArray(tmp_path / meta["file"], meta), meta


@pytest.mark.parametrize("chunk", [1, 7, 16, 64])
def test_round_trip_is_exact_for_every_index_form(tmp_path, chunk):
    rng = np.random.default_rng(chunk)
    arr = rng.integers(0, 256, (3, 50, 5, 4, 3), dtype=np.uint8)
    arr[:, ::3] = arr[:, :1]  # some repetition to compress
    a, meta = _stored(tmp_path, arr, chunk)
    assert a.shape == arr.shape and a.dtype == arr.dtype and a.ndim == 5 and len(a) == 3
    assert np.array_equal(np.asarray(a), arr)
    assert meta["data_sha256"] == hashlib.sha256(arr.tobytes()).hexdigest()
    for n in range(3):
        assert np.array_equal(a[n], arr[n])
        assert np.array_equal(a[-1 - n, 49], arr[-1 - n, 49])
    for key in [(1, slice(3, 40)), (2, slice(0, 50)), (0, slice(45, 80)), (1, slice(10, 10)),
                (0, 17), (1, slice(5, 20), 2), (2, slice(None), slice(1, 3)), slice(1, 3),
                slice(0, 0), (0, slice(0, 50, 3))]:
        assert np.array_equal(a[key], arr[key]), key
    flat = a.reshape(150, 5, 4, 3)
    for s in (slice(0, 7), slice(45, 105), slice(140, 160)):
        assert np.array_equal(flat[s], arr.reshape(150, 5, 4, 3)[s])


def test_random_windows_and_loader_batches_equal_raw(sets):
    raw, comp = (ShardedDataset(d) for d in sets)
    assert raw.keys == comp.keys and len(raw) == len(comp) == 4
    assert isinstance(comp.shards[0].arrays["frames"], ChunkedArray)
    rng = np.random.default_rng(0)
    for _ in range(20):
        i, start = int(rng.integers(4)), int(rng.integers(0, 100))
        length = int(rng.integers(1, 100 - start + 1))
        a, b = raw.window(i, start, length), comp.window(i, start, length)
        assert all(np.array_equal(a[k], b[k]) for k in a)
    idx = rng.integers(0, 4, 6)
    starts = rng.integers(0, 100 - 32 + 1, 6)
    a = gather(raw, idx, starts, 32, ["frames", "action", "pose"])
    b = gather(comp, idx, starts, 32, ["frames", "action", "pose"])
    assert all(np.array_equal(a[k], b[k]) for k in a)


def test_stored_hashes_and_manifest(sets):
    raw, comp = (json.loads((d / "manifest.json").read_text()) for d in sets)
    for e_raw, e_comp in zip(raw["shards"], comp["shards"]):
        f_raw, f_comp = e_raw["files"].pop("frames"), e_comp["files"].pop("frames")
        assert e_raw == e_comp  # every other key stored and hashed as before
        assert f_comp["codec"] == "zstd-3" and f_comp["file"] == "frames.l2fs"
        # data_sha256 is the hash of the raw .npy file's data: the decoded frames are the same
        data = (sets[0] / e_raw["name"] / "frames.npy").read_bytes()
        npy = np.load(sets[0] / e_raw["name"] / "frames.npy", mmap_mode="r")
        assert f_comp["data_sha256"] == hashlib.sha256(data[len(data) - npy.nbytes:]).hexdigest()
        assert f_comp["shape"] == f_raw["shape"]
        assert (sets[1] / e_comp["name"] / "frames.l2fs").stat().st_size * 3 < npy.nbytes
    assert comp["config"]["frame_store"] == "zstd-3" and "frame_store" not in raw["config"]
    assert json.loads((sets[1] / "dataset.json").read_text())["frame_store"] == "zstd-3"
    assert "frame_store" not in json.loads((sets[0] / "dataset.json").read_text())


def test_same_bytes_again_resumes_and_refuses_the_other_store(sets, tmp_path):
    again = generate_maze("cpu-few-s", tmp_path / "again", frame_store="zstd", **TINY)
    for e in json.loads((sets[1] / "manifest.json").read_text())["shards"]:
        assert (again / e["name"] / "frames.l2fs").read_bytes() == (
            sets[1] / e["name"] / "frames.l2fs").read_bytes()
    assert generate_maze("cpu-few-s", sets[1], frame_store="zstd-3", **TINY) == sets[1]
    with pytest.raises(DatasetError, match="frame_store"):
        generate_maze("cpu-few-s", sets[1], **TINY)
    with pytest.raises(DatasetError, match="--frame-store"):
        parse_store("lz4")


def test_verify_detects_a_corrupted_or_truncated_store(sets, tmp_path):
    assert verify_dataset(sets[1], progress=False)["shards"] == 2
    import shutil
    bad = shutil.copytree(sets[1], tmp_path / "bad")
    path = bad / "shard-00001" / "frames.l2fs"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match="shard-00001/frames.l2fs: checksum mismatch"):
        verify_dataset(bad, progress=False)
    path.write_bytes(bytes(data[:-10]))
    with pytest.raises(DatasetError, match="truncated"):
        ShardedDataset(bad).window(3)
    assert main(["verify", str(bad), "--no-progress"]) == 2


def test_decoded_checksum_catches_a_store_whose_file_hash_was_rewritten(sets, tmp_path):
    """A file that decodes to other frames is caught even if its sha256 entry were updated."""
    import shutil
    bad = shutil.copytree(sets[1], tmp_path / "bad2")
    m = json.loads((bad / "manifest.json").read_text())
    meta = m["shards"][0]["files"]["frames"]
    frames = np.asarray(ShardedDataset(bad).shards[0].arrays["frames"]).copy()
    frames[0, 0, 0, 0, 0] ^= 1
    new = EncodedArray(frames, 3, meta["chunk"]).write_into(bad / "shard-00000", "frames")
    meta["sha256"] = new["sha256"]
    (bad / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(DatasetError, match="decoded frames' checksum mismatch"):
        verify_dataset(bad, progress=False)


def test_parts_join_to_the_single_compressed_run(sets, tmp_path):
    root = tmp_path / "parts"
    for i in (2, 1):
        generate_maze("cpu-few-s", root, part=(i, 2), frame_store="zstd", **TINY)
    join_parts([root])
    files = lambda d: {p.relative_to(d).as_posix(): p.read_bytes()  # noqa: E731
                       for p in sorted(d.rglob("*")) if p.is_file() and p.name != "manifest.json"}
    assert files(root) == files(sets[1])
    verify_dataset(root, progress=False)


def test_cli_flag_and_refusals(tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["generate", "maze", "--dataset", "cpu-few-s", "--scale", "0.004", "--out",
                 str(out), "--frame-store", "zstd-1", "--no-progress"]) == 0
    assert json.loads((out / "dataset.json").read_text())["frame_store"] == "zstd-1"
    assert main(["generate", "cartpole", "--dataset", "1-env", "--out", str(tmp_path / "c"),
                 "--frame-store", "zstd"]) == 2
    assert main(["generate", "maze", "--dataset", "cpu-few-s", "--view", "topdown",
                 "--out", str(tmp_path / "t"), "--frame-store", "zstd"]) == 2
    assert "--frame-store" in capsys.readouterr().err


def test_compressed_set_trains_and_evaluates_like_raw(sets, tmp_path):
    """Stage 1 on frames: the VAE's training (random single frames, held-out PSNR) and the
    encoded latent store are the same from either store."""
    from l2world.config import build
    from l2world.train.encode import encode_dataset
    from l2world.train.vae import train_vae
    from l2world.train.vae_config import PRESETS, VAETrainConfig
    cfg = build(VAETrainConfig, PRESETS, ["tiny"], {"resolution": 32, "max_steps": 4,
                                                    "eval_every": 2})
    runs = [train_vae(cfg, d, tmp_path / f"vae-{d.name}", progress=False) for d in sets]
    rows = [[{k: v for k, v in json.loads(line).items()
              if k not in ("data_s", "step_s", "frames_per_s", "seconds", "time")}
             for line in (r / "metrics.jsonl").read_text().splitlines()] for r in runs]
    assert rows[0] == rows[1] and any("eval_psnr" in r for r in rows[0])
    lat = [encode_dataset(runs[0], d, tmp_path / f"lat-{d.name}", progress=False) for d in sets]
    a, b = (ShardedDataset(d) for d in lat)
    for k in ("latent_mean", "latent_std", "action"):
        assert np.array_equal(a.column(k), b.column(k)), k


def test_paper_plan_stores_its_frames_compressed():
    """The paper plan generates with --frame-store zstd; its dry run counts the measured ratio."""
    from l2world import demo_maze as dm
    from l2world import plan_resources as pr
    assert dm.PLANS["paper"].frame_store == "zstd"
    assert all(p.frame_store == "raw" for k, p in dm.PLANS.items() if k != "paper")
    stages, _ = pr.plan_stages("paper", timing=False)
    gen = {s.name: s for s in stages}["generate many"]
    ratio = pr.figures()["frame_store_ratio"].value
    assert gen.disk_raw > 128 * 128 * 3 * gen.frames
    assert abs(gen.disk_raw / gen.disk_stored - ratio) < 0.2 * ratio
    assert "frame_store_ratio" in gen.sources


def test_bench_measures_candidates_and_the_store(sets):
    from l2world.bench.frame_store import bench_frame_store
    r = bench_frame_store(str(sets[0]), frames=120, names=["zstd-1 chunk 16", "png-1"], reads=5,
                          window=8)
    assert sorted(r["candidates"]) == ["png-1 per frame", "zstd-1 chunk 16"]
    assert all(c["exact"] and c["ratio"] > 1 for c in r["candidates"].values())
    assert r["sample_frames"] == 120 and r["store"]["codec"] == "zstd-3"
    assert r["store"]["reads"]["windows"]["frames_per_cpu_s"] > 0
    assert bench_frame_store(str(sets[1]), frames=50, names=["zstd-3 chunk 1"], reads=2)[
        "store"]["ratio"] > 1  # a compressed set is benched from its decoded frames
